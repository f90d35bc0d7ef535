//! Frozen text encoders for task conditioning: CLIP's text transformer (the paper) and T5's encoder (ablation).
#![deny(missing_docs)]
