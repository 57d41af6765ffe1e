//! Real-time set-up of the calling thread (`mlockall`, prefaulting,
//! `SCHED_FIFO`, CPU affinity): the protocol crate's
//! [`flexlink_protocol::rt::setup`], which the driver kit uses too, so the
//! controller and every driver run one implementation. The config's `[rt]`
//! section converts itself into it (`RtConfig::setup` in flexlink-model).

pub use flexlink_protocol::rt::setup::*;
