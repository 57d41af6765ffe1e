//! The operator bridge: the daemon's non-RT side of a control request,
//! between the `<p>/control` server and the RT loop.
//!
//! One request is in flight at a time. [`OperatorBridge::submit`] gives it
//! a deadline on the loop's clock (`CLOCK_MONOTONIC`, the client's own
//! [`ControlRequest::deadline_ns`] or [`DEFAULT_REQUEST_WINDOW_NS`] from
//! receipt, never more than [`MAX_REQUEST_WINDOW_NS`]), arms the
//! [`RequestGate`] and queues it for the loop; [`OperatorBridge::poll`]
//! then waits, without blocking, for the loop's [`OperatorReply`]. Once the
//! deadline has passed it cancels the request through the gate: if that
//! succeeds the loop will never apply it and the answer is
//! [`outcome::EXPIRED`], nothing changed; if the loop had already taken it,
//! its reply is on the way and the bridge waits [`TAKEN_GRACE_NS`] more for
//! it, after which the answer is [`outcome::UNKNOWN`]: the truth is then
//! in the status and in a `get`.
//!
//! A `get` that the loop cannot answer in time is answered from the newest
//! status the loop published: the loop publishes one after every request
//! it applies, so the status is never older than a change it made.
//!
//! Every answer carries the mode and the parameters: the loop's, or the
//! newest status's when the loop did not answer.

use std::sync::Arc;

use crate::protocol::{
    ControlRequest, ControlResponse, ControllerStatus, DEFAULT_REQUEST_WINDOW_NS,
    MAX_REQUEST_WINDOW_NS, outcome, request_kind,
};
use crate::runtime::{Decision, LoopShared, OperatorReply, OperatorRequest, RequestGate};

/// How long the bridge waits for the reply to a request the loop took
/// before its deadline [ns] (200 ms). The loop replies within the same
/// cycle; only a stalled machine takes longer.
pub const TAKEN_GRACE_NS: u64 = 200_000_000;

/// The request in flight.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    id: u64,
    kind: u32,
    received_ns: u64,
    deadline_ns: u64,
    /// Set when the cancel at the deadline failed: the loop has it, and
    /// this is when the bridge stops waiting for its reply.
    give_up_ns: Option<u64>,
}

/// The daemon's side of the operator requests (see the module docs).
pub struct OperatorBridge {
    requests: rtrb::Producer<OperatorRequest>,
    replies: rtrb::Consumer<OperatorReply>,
    shared: Arc<LoopShared>,
    next_id: u64,
    in_flight: Option<InFlight>,
}

impl OperatorBridge {
    /// A bridge over the rings to the loop and its shared state.
    pub fn new(
        requests: rtrb::Producer<OperatorRequest>,
        replies: rtrb::Consumer<OperatorReply>,
        shared: Arc<LoopShared>,
    ) -> Self {
        Self {
            requests,
            replies,
            shared,
            next_id: 1,
            in_flight: None,
        }
    }

    /// Whether no request is in flight (a new one may be submitted).
    pub fn idle(&self) -> bool {
        self.in_flight.is_none()
    }

    fn gate(&self) -> &RequestGate {
        &self.shared.requests
    }

    /// Takes a new request received at `now_ns`. Returns the answer at once
    /// if there is nothing to wait for (its deadline has passed, the queue
    /// is full, or another request is in flight); otherwise `None`, and
    /// [`Self::poll`] gives the answer later.
    pub fn submit(
        &mut self,
        req: &ControlRequest,
        now_ns: u64,
        newest: Option<&ControllerStatus>,
    ) -> Option<ControlResponse> {
        let deadline_ns = match req.deadline_ns {
            0 => now_ns.saturating_add(DEFAULT_REQUEST_WINDOW_NS),
            d => d.min(now_ns.saturating_add(MAX_REQUEST_WINDOW_NS)),
        };
        if self.in_flight.is_some() {
            return Some(from_status(
                outcome::REFUSED,
                newest,
                "controller busy: another request is in flight; nothing changed",
            ));
        }
        if now_ns >= deadline_ns {
            return Some(from_status(
                outcome::EXPIRED,
                newest,
                "not applied: the request's deadline had passed when the controller received it; \
                 nothing changed",
            ));
        }
        // Replies to requests that were cancelled or given up on.
        while self.replies.pop().is_ok() {}
        let id = self.next_id;
        self.next_id += 1;
        self.gate().arm(id);
        let queued = OperatorRequest {
            id,
            deadline_ns,
            request: *req,
        };
        if self.requests.push(queued).is_err() {
            self.gate().cancel(id);
            // Full of requests the loop has not reached: it is stuck.
            return Some(from_status(
                outcome::EXPIRED,
                newest,
                "not applied: the control loop has not taken the last requests (queue full); \
                 nothing changed",
            ));
        }
        self.in_flight = Some(InFlight {
            id,
            kind: req.kind,
            received_ns: now_ns,
            deadline_ns,
            give_up_ns: None,
        });
        None
    }

    /// Advances the request in flight at `now_ns`; returns its answer once
    /// it is decided (see the module docs), `None` while it is not (or
    /// nothing is in flight).
    pub fn poll(
        &mut self,
        now_ns: u64,
        newest: Option<&ControllerStatus>,
    ) -> Option<ControlResponse> {
        let f = self.in_flight?;
        while let Ok(r) = self.replies.pop() {
            if r.id == f.id {
                self.in_flight = None;
                return Some(answer(&f, &r));
            }
        }
        let waited_ms = (now_ns.saturating_sub(f.received_ns)) / 1_000_000;
        match f.give_up_ns {
            None if now_ns >= f.deadline_ns => {
                if self.gate().cancel(f.id) {
                    self.in_flight = None;
                    if f.kind == request_kind::GET
                        && let Some(s) = newest
                    {
                        let mut r = from_status(outcome::APPLIED, Some(s), "");
                        r.set_message(&format!(
                            "from the status of cycle {}: the control loop reached no cycle \
                             boundary within {waited_ms} ms",
                            s.cycles
                        ));
                        return Some(r);
                    }
                    let mut r = from_status(outcome::EXPIRED, newest, "");
                    r.set_message(&format!(
                        "not applied: the control loop reached no cycle boundary within \
                         {waited_ms} ms (a silent plant?); cancelled, nothing changed"
                    ));
                    return Some(r);
                }
                // Taken: the loop decided before the deadline; its reply
                // is on the way.
                self.in_flight = Some(InFlight {
                    give_up_ns: Some(now_ns.saturating_add(TAKEN_GRACE_NS)),
                    ..f
                });
                None
            }
            Some(give_up) if now_ns >= give_up => {
                self.in_flight = None;
                Some(from_status(
                    outcome::UNKNOWN,
                    newest,
                    "outcome unknown: the control loop took the request but did not answer in \
                     time; see `flexlink get` or the status",
                ))
            }
            _ => None,
        }
    }
}

/// A response with the mode and parameters of the newest status (if any).
fn from_status(outcome: u32, s: Option<&ControllerStatus>, message: &str) -> ControlResponse {
    let mut r = ControlResponse {
        outcome,
        ..ControlResponse::default()
    };
    if let Some(s) = s {
        r.mode = s.mode;
        r.f_d = s.f_d;
        r.kpf = s.kpf;
        r.structural_enabled = s.structural_enabled;
    }
    r.set_message(message);
    r
}

/// The answer to the loop's reply `r` to request `f`.
fn answer(f: &InFlight, r: &OperatorReply) -> ControlResponse {
    let mut resp = ControlResponse {
        mode: r.mode,
        f_d: r.live.desired_force,
        kpf: r.live.kpf,
        structural_enabled: u32::from(r.live.structural),
        ..ControlResponse::default()
    };
    match r.decision {
        Decision::Applied => {
            resp.outcome = outcome::APPLIED;
            resp.set_message(match f.kind {
                request_kind::GET => "ok",
                request_kind::SET => "applied at one cycle boundary",
                _ => "accepted",
            });
        }
        Decision::Refused(refusal) => {
            resp.outcome = outcome::REFUSED;
            resp.set_message(&format!("refused: {refusal}"));
        }
        Decision::Expired | Decision::Cancelled => {
            resp.outcome = outcome::EXPIRED;
            resp.set_message(
                "not applied: the control loop reached it only after its deadline; nothing changed",
            );
        }
    }
    resp
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::{Controller, ControllerParams};
    use crate::protocol::{mode, param};
    use crate::runtime::decide;
    use flexlink_model::config::Config;
    use flexlink_model::stability::force_margin::KpfLimits;

    const MS: u64 = 1_000_000;

    struct Rig {
        bridge: OperatorBridge,
        loop_requests: rtrb::Consumer<OperatorRequest>,
        loop_replies: rtrb::Producer<OperatorReply>,
        shared: Arc<LoopShared>,
        ctrl: Controller,
    }

    fn rig() -> Rig {
        let loaded = Config::load(None).unwrap();
        let cfg = &loaded.config;
        let params =
            ControllerParams::from_config(cfg, &loaded.gains, loaded.flexlink.as_ref(), true)
                .unwrap()
                .with_kpf_limits(KpfLimits::from_points(&[(0.05, 0.4), (60.0, 0.4)]).unwrap())
                .unwrap();
        let (req_tx, req_rx) = rtrb::RingBuffer::new(16);
        let (rep_tx, rep_rx) = rtrb::RingBuffer::new(16);
        let shared = Arc::new(LoopShared::default());
        Rig {
            bridge: OperatorBridge::new(req_tx, rep_rx, shared.clone()),
            loop_requests: req_rx,
            loop_replies: rep_tx,
            shared,
            ctrl: Controller::new(params),
        }
    }

    impl Rig {
        /// One cycle boundary of the loop at `now`.
        fn boundary(&mut self, now: u64) {
            while let Ok(req) = self.loop_requests.pop() {
                let decision = decide(&mut self.ctrl, &self.shared.requests, &req, now);
                let _ = self.loop_replies.push(OperatorReply {
                    id: req.id,
                    decision,
                    mode: self.ctrl.mode().wire(),
                    live: self.ctrl.live(),
                });
            }
        }
    }

    fn set_fd(value: f64, deadline_ns: u64) -> ControlRequest {
        ControlRequest::set(&[(param::FORCE_DESIRED, value)], deadline_ns).unwrap()
    }

    #[test]
    fn a_request_the_loop_answers_in_time_is_applied() {
        let mut r = rig();
        assert!(r.bridge.submit(&set_fd(3.0, 0), 1_000 * MS, None).is_none());
        assert!(r.bridge.poll(1_001 * MS, None).is_none());
        r.boundary(1_002 * MS);
        let resp = r.bridge.poll(1_003 * MS, None).unwrap();
        assert_eq!(resp.outcome, outcome::APPLIED, "{}", resp.message());
        assert!(r.bridge.idle());
    }

    #[test]
    fn a_request_that_timed_out_is_never_applied_later() {
        let mut r = rig();
        let before = r.ctrl.live();
        let stop = ControlRequest::new(request_kind::STOP, 0);
        for (k, req) in [set_fd(7.0, 0), stop].iter().enumerate() {
            let t0 = 1_000 * MS * (k as u64 + 1);
            assert!(r.bridge.submit(req, t0, None).is_none());
            // The loop is stuck (a silent lockstep plant): the deadline
            // passes, the bridge cancels and says so.
            let resp = r.bridge.poll(t0 + DEFAULT_REQUEST_WINDOW_NS, None).unwrap();
            assert_eq!(resp.outcome, outcome::EXPIRED, "{}", resp.message());
            assert!(resp.message().contains("nothing changed"));
        }
        // The plant comes back: the loop reaches its boundary, the queued
        // requests are refused, nothing changed.
        r.boundary(10_000 * MS);
        r.ctrl.step(None, 0.0);
        assert_eq!(r.ctrl.live(), before);
        assert_ne!(r.ctrl.mode().wire(), mode::STOPPED);
    }

    #[test]
    fn the_loop_never_applies_a_request_past_its_deadline() {
        let mut r = rig();
        let before = r.ctrl.live();
        assert!(r.bridge.submit(&set_fd(7.0, 0), 1_000 * MS, None).is_none());
        // The loop reaches the boundary late, before the bridge gave up.
        r.boundary(1_000 * MS + DEFAULT_REQUEST_WINDOW_NS);
        let resp = r
            .bridge
            .poll(1_000 * MS + DEFAULT_REQUEST_WINDOW_NS, None)
            .unwrap();
        assert_eq!(resp.outcome, outcome::EXPIRED, "{}", resp.message());
        r.ctrl.step(None, 0.0);
        assert_eq!(r.ctrl.live(), before);
    }

    #[test]
    fn a_taken_request_without_a_reply_is_unknown_and_a_get_answers_from_the_status() {
        let mut r = rig();
        let t0 = 1_000 * MS;
        assert!(r.bridge.submit(&set_fd(3.0, 0), t0, None).is_none());
        // The loop takes it and stalls before replying.
        let req = r.loop_requests.pop().unwrap();
        assert!(r.shared.requests.take(req.id));
        let deadline = t0 + DEFAULT_REQUEST_WINDOW_NS;
        assert!(
            r.bridge.poll(deadline, None).is_none(),
            "taken: keep waiting"
        );
        let resp = r.bridge.poll(deadline + TAKEN_GRACE_NS, None).unwrap();
        assert_eq!(resp.outcome, outcome::UNKNOWN, "{}", resp.message());
        // A get while the loop is stuck: the newest status is the truth.
        let status = ControllerStatus {
            cycles: 42,
            f_d: 3.0,
            kpf: 0.2,
            mode: mode::APPROACH,
            ..ControllerStatus::default()
        };
        let get = ControlRequest::new(request_kind::GET, 0);
        let t1 = 2_000 * MS;
        assert!(r.bridge.submit(&get, t1, Some(&status)).is_none());
        let resp = r
            .bridge
            .poll(t1 + DEFAULT_REQUEST_WINDOW_NS, Some(&status))
            .unwrap();
        assert_eq!(resp.outcome, outcome::APPLIED);
        assert_eq!((resp.f_d, resp.mode), (3.0, mode::APPROACH));
        assert!(resp.message().contains("cycle 42"), "{}", resp.message());
    }

    #[test]
    fn deadlines_come_from_the_client_and_are_bounded() {
        let mut r = rig();
        let t0 = 1_000 * MS;
        // Already past when received: expired at once, never queued.
        let resp = r.bridge.submit(&set_fd(3.0, t0 - 1), t0, None).unwrap();
        assert_eq!(resp.outcome, outcome::EXPIRED);
        assert!(r.loop_requests.pop().is_err());
        // A deadline an hour away is cut to the maximum window.
        assert!(
            r.bridge
                .submit(&set_fd(3.0, t0 + 3_600_000 * MS), t0, None)
                .is_none()
        );
        assert_eq!(
            r.loop_requests.peek().unwrap().deadline_ns,
            t0 + MAX_REQUEST_WINDOW_NS
        );
    }
}
