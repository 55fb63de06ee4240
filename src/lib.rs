//! railquake: a wayside earthquake alarm daemon for high-speed railways.
pub mod sim;
pub mod types;
