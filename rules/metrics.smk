# Rules of the 'metrics' stage (see docs/design.md).
