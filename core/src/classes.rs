//! (module under construction: classes)
