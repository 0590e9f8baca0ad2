//! (module under construction: graph)
