//! lls-bake (being written)
