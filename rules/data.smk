# Rules of the 'data' stage (see docs/design.md).
