//! lls-render (being written)
