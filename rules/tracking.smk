# Rules of the 'tracking' stage (see docs/design.md).
