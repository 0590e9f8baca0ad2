//! (module under construction: grid)
