//! (module under construction: warp)
