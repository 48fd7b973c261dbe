# Rules of the 'hitl' stage (see docs/design.md).
