//! (module under construction: sparse_depth)
