//! (module under construction: camera)
