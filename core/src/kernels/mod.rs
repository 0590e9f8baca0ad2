//! (module under construction: kernels)
