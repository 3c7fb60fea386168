//! A batch of environments stepped in parallel with rayon.
