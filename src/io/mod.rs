//! Translation between wire bytes (SocketCAN frames, iceoryx2 payloads) and the plain types of
//! [`crate::types`]; the input-adapter contract every source implements. No decision logic lives here.
pub mod can;
pub mod input;
