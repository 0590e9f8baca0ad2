//! (module under construction: bits)
