//! convert: (being written)
