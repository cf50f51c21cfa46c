//! Check (being written)
