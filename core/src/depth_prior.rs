//! (module under construction: depth_prior)
