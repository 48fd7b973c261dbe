# Rules of the 'contrastive' stage (see docs/design.md).
