//! The kit's clock: the protocol crate's `CLOCK_MONOTONIC`, under the
//! names the kit has always exported.

/// `CLOCK_MONOTONIC` now [ns] ([`flexlink_protocol::clock::now_ns`]).
pub use flexlink_protocol::clock::now_ns as monotonic_ns;
/// Sleeps until an absolute `CLOCK_MONOTONIC` deadline [ns]
/// ([`flexlink_protocol::clock::sleep_until`]).
pub use flexlink_protocol::clock::sleep_until as sleep_until_ns;
