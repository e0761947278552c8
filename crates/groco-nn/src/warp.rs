//! (losses helper: to be written)
