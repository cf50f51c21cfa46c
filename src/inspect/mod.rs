//! inspect: (being written)
