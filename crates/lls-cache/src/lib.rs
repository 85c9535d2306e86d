//! lls-cache (being written)
