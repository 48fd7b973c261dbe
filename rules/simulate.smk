# Rules of the 'simulate' stage (see docs/design.md).
