//! (module under construction: pictures)
