//! The end-to-end tests across the crates, as one test binary (one link of the trainer and
//! candle instead of one per file): the command line in-process, its files, bad input,
//! training and evaluation.

mod bad_input;
mod cli;
mod common;
mod dagger;
mod eval;
mod generate;
mod simulate;
mod soak;
mod train;
