//! railquake: a wayside earthquake alarm daemon for high-speed railways.
pub mod io;
pub mod types;
