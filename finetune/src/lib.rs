//! Fine-tuning recipes on top of the trainer.
#![deny(missing_docs)]
