//! (module under construction: kitti)
