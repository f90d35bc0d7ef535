//! A small pickle virtual machine that understands the opcodes and the numpy/torch globals our inputs use and
//! executes nothing else: unknown globals become opaque values, never calls.
#![deny(missing_docs)]
