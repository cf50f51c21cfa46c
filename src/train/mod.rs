//! train: (being written)
