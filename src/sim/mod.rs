//! The embedded train–track–bridge simulator and the EAT sweep built on it.

pub mod sweep;
