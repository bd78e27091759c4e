//! The xrcal service and command line. `main.rs` only parses arguments; everything else lives
//! here so tests and benchmarks use the same code.

pub mod auth;
pub mod blobs;
pub mod budget;
pub mod cli;
pub mod clock;
pub mod config;
pub mod demo;
pub mod export;
pub mod http;
pub mod ids;
pub mod ingest;
pub mod janitor;
pub mod mcap_write;
pub mod metrics;
pub mod notify;
pub mod render;
pub mod service;
pub mod storage;
pub mod threads;
pub mod worker;
