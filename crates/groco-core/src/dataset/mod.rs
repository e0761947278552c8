//! (data helper: to be written)
