//! The network: HTTP calls with the bearer token ([`http`]), every API path the client builds
//! ([`routes`]), the edit stream's WebSocket with its reconnects ([`socket`]), and decoding the
//! job's image with the browser's decoder ([`image`]).

pub mod http;
pub mod image;
pub mod routes;
pub mod socket;

pub use http::{API_PREFIX, Api};
pub use image::decode_image;
