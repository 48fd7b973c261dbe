# Rules of the 'report' stage (see docs/design.md).
