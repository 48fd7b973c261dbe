# Rules of the 'performance' stage (see docs/design.md).
