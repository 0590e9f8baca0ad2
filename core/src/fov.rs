//! (module under construction: fov)
