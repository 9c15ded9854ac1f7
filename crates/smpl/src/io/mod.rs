//! Reading and writing SMPL model files (`.npz`, `.pkl`).
