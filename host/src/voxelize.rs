//! (module under construction: voxelize)
