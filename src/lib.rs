//! railquake: a wayside earthquake alarm daemon for high-speed railways.
//!
//! Data flows one way (DESIGN.md §1): [`io`] decodes samples and train reports, [`alarm::Engine`]
//! decides, [`io`] publishes alarms and the heartbeat, [`record`] writes episodes. [`eat`] holds the
//! threshold table the engine compares against. See ARCHITECTURE.md for the codemap and invariants.

pub mod alarm;
pub mod config;
pub mod demo;
pub mod eat;
pub mod io;
pub mod logging;
pub mod pipeline;
pub mod record;
pub mod replay;
pub mod service;
pub mod sim;
pub mod status;
pub mod trust;
pub mod types;
