//! The avdc command-line tools. Each binary in `src/bin/` only parses its arguments and calls a library;
//! exit codes are shared: 0 done, 1 error, 2 usage, 3 locked by another run.
#![deny(missing_docs)]
