//! (module under construction: pose)
