//! CPU affinity of whole groups of threads (the daemon's non-RT threads
//! off the RT core): the protocol crate's
//! [`flexlink_protocol::rt::affinity`], shared with the driver kit.

pub use flexlink_protocol::rt::affinity::*;
