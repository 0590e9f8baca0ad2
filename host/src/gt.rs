//! (module under construction: gt)
