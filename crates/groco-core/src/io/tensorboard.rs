//! (logging helper: to be written)
