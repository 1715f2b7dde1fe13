"""RGB-D data: frame and sequence types, dataset readers, the synthetic dynamic generator."""
