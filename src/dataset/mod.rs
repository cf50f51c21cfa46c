//! dataset: (being written)
