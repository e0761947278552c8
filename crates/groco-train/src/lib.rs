//! groco-train (to be written)
