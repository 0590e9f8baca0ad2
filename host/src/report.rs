//! (module under construction: report)
