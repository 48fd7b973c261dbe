# Rules of the 'models' stage (see docs/design.md).
