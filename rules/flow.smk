# Rules of the 'flow' stage (see docs/design.md).
