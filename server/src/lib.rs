//! The xrcal service and command line. `main.rs` only parses arguments; everything else lives
//! here so tests and benchmarks use the same code.

pub mod cli;
pub mod ingest;
pub mod mcap_write;
