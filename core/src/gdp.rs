//! (module under construction: gdp)
