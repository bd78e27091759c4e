//! The network: HTTP calls with the bearer token ([`http`]; every path comes from
//! `xrcal_shared::protocol::routes`), the edit stream's WebSocket with its reconnects
//! ([`socket`]), and decoding the job's image with the browser's decoder ([`image`]).

pub mod http;
pub mod image;
pub mod socket;

pub use http::Api;
pub use image::decode_image;
