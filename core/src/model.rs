//! (module under construction: model)
