//! Run folders and the checkpoint store: atomic writes, retention, locks.
#![deny(missing_docs)]
