//! (module under construction: plan)
