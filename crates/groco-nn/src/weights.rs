//! (networks helper: to be written)
