//! The operator services: the controller's status stream and its control
//! requests. None of this runs on the RT thread.
//!
//! - [`StatusPublisher`] (daemon, non-RT thread) and [`StatusSubscriber`]
//!   (CLI, monitors) carry [`ControllerStatus`] on `<p>/status`, with a
//!   history of one so that a CLI started late sees the newest status. The
//!   service allows [`STATUS_MAX_SUBSCRIBERS`] watchers at once; one more
//!   gets [`IoError::NoSubscriberSlot`], which says so.
//! - [`ControlServer`] (daemon, polled without blocking by its non-RT
//!   thread) and [`ControlClient`] (CLI) carry [`ControlRequest`] →
//!   [`ControlResponse`] on `<p>/control` (iceoryx2 request-response).
//!
//! The CLI side only *opens* services: if no controller created them it
//! gets [`IoError::NotRunning`] rather than creating an orphan service.

use core::time::Duration;
use std::time::Instant;

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::client::Client;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::builder::request_response::RequestResponseOpenError;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::service::port_factory::request_response::PortFactory as ReqResFactory;
use iceoryx2::service::port_factory::server::ServerCreateError;

use super::rt_service::RtService;
use crate::io::{IoError, PortKind, ServiceKind};
use crate::protocol::clock::now_ns;
use crate::protocol::service::{
    IpcOptions, MAX_CONTROL_CLIENTS, SAMPLE_BUFFER, STATUS_HISTORY, STATUS_MAX_SUBSCRIBERS, Setup,
    open_pubsub, port_error, single_publisher,
};
use crate::protocol::{ControlRequest, ControlResponse, ControllerStatus};

/// How often the CLI side polls while it waits [ms]. iceoryx2's event
/// wake-ups would be finer but cost a second service per pattern; an
/// operator does not notice 1 ms.
const POLL_INTERVAL: Duration = Duration::from_millis(1);
/// How long past its deadline a client still waits for the answer to a
/// request: the controller answers within [`crate::bridge::TAKEN_GRACE_NS`]
/// (200 ms) of the deadline, plus its poll interval.
pub const ANSWER_GRACE: Duration = Duration::from_secs(1);
/// Most requests one [`ControlServer::poll`] answers, so a flood of
/// requests cannot stall the daemon's non-RT thread.
const MAX_REQUESTS_PER_POLL: usize = 32;

/// Publishes [`ControllerStatus`] on `<p>/status` as its single publisher
/// (daemon side). Publishing does not allocate (it runs on
/// [`RtService`]), so it may be called from any thread that built it.
///
/// A subscriber that joins gets the newest status (history 1) when this
/// publisher next publishes.
pub struct StatusPublisher {
    publisher: Publisher<RtService, ControllerStatus, ()>,
    _service: PubSubFactory<RtService, ControllerStatus, ()>,
    _node: Node<RtService>,
}

impl StatusPublisher {
    /// Opens or creates `<p>/status` and becomes its one publisher; a
    /// second live controller gets [`IoError::AlreadyRunning`].
    pub fn open(opts: &IpcOptions) -> Result<Self, IoError> {
        let setup = Setup::<RtService>::new(opts, "flexlinkd-status")?;
        let service =
            open_pubsub::<_, ControllerStatus>(&setup, ServiceKind::Status, STATUS_HISTORY)?;
        let publisher = single_publisher(&opts.prefix, &service, ServiceKind::Status)?;
        Ok(Self {
            publisher,
            _service: service,
            _node: setup.node,
        })
    }

    /// Publishes one status sample.
    pub fn publish(&mut self, status: &ControllerStatus) -> Result<(), IoError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|source| IoError::Loan {
                service: ServiceKind::Status,
                source,
            })?;
        sample
            .write_payload(*status)
            .send()
            .map(|_| ())
            .map_err(|source| IoError::Send {
                service: ServiceKind::Status,
                source,
            })
    }
}

/// Reads [`ControllerStatus`] from `<p>/status` (CLI side).
pub struct StatusSubscriber {
    subscriber: Subscriber<ipc::Service, ControllerStatus, ()>,
    _service: PubSubFactory<ipc::Service, ControllerStatus, ()>,
    _node: Node<ipc::Service>,
}

impl StatusSubscriber {
    /// Opens `<p>/status`; [`IoError::NotRunning`] if no controller created
    /// it.
    pub fn open(opts: &IpcOptions) -> Result<Self, IoError> {
        let setup = Setup::<ipc::Service>::new(opts, "flexlink-status")?;
        let name = setup.service_name(ServiceKind::Status)?;
        let service = setup
            .node
            .service_builder(&name)
            .publish_subscribe::<ControllerStatus>()
            .open()
            .map_err(|e| match e {
                PublishSubscribeOpenError::DoesNotExist => IoError::NotRunning {
                    prefix: opts.prefix.clone(),
                    service: ServiceKind::Status,
                },
                PublishSubscribeOpenError::ExceedsMaxNumberOfNodes => IoError::NoSubscriberSlot {
                    prefix: opts.prefix.clone(),
                    service: ServiceKind::Status,
                    limit: STATUS_MAX_SUBSCRIBERS,
                },
                e => setup.open_error(ServiceKind::Status, e),
            })?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(SAMPLE_BUFFER)
            .create()
            .map_err(|e| match e {
                // Every slot is held by another watcher: say so, rather
                // than iceoryx2's ExceedsMaxSupportedSubscribers.
                SubscriberCreateError::ExceedsMaxSupportedSubscribers => {
                    IoError::NoSubscriberSlot {
                        prefix: opts.prefix.clone(),
                        service: ServiceKind::Status,
                        limit: service.static_config().max_subscribers(),
                    }
                }
                e => port_error(ServiceKind::Status, PortKind::Subscriber, e),
            })?;
        Ok(Self {
            subscriber,
            _service: service,
            _node: setup.node,
        })
    }

    /// The newest status received since the previous call, if any.
    pub fn latest(&mut self) -> Result<Option<ControllerStatus>, IoError> {
        let mut newest = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|source| IoError::Receive {
                service: ServiceKind::Status,
                source,
            })?
        {
            newest = Some(*sample.payload());
        }
        Ok(newest)
    }

    /// Waits up to `timeout` for a status sample (the history sample counts)
    /// and returns the newest; [`IoError::Timeout`] if none came.
    pub fn wait(&mut self, timeout: Duration) -> Result<ControllerStatus, IoError> {
        let start = Instant::now();
        loop {
            if let Some(status) = self.latest()? {
                return Ok(status);
            }
            if start.elapsed() >= timeout {
                return Err(IoError::Timeout {
                    service: ServiceKind::Status,
                    waited: timeout,
                });
            }
            std::thread::sleep(POLL_INTERVAL);
        }
    }
}

/// Answers operator requests on `<p>/control` as its single server
/// (daemon side, polled by the non-RT thread).
pub struct ControlServer {
    server: Server<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    service: ReqResFactory<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    _node: Node<ipc::Service>,
}

impl ControlServer {
    /// Opens or creates `<p>/control` and becomes its one server; a second
    /// live controller gets [`IoError::AlreadyRunning`].
    pub fn open(opts: &IpcOptions) -> Result<Self, IoError> {
        let setup = Setup::<ipc::Service>::new(opts, "flexlinkd-control")?;
        let name = setup.service_name(ServiceKind::Control)?;
        let service = setup
            .node
            .service_builder(&name)
            .request_response::<ControlRequest, ControlResponse>()
            .max_servers(1)
            .max_clients(MAX_CONTROL_CLIENTS)
            .open_or_create()
            .map_err(|e| setup.open_error(ServiceKind::Control, e))?;
        let already = || IoError::AlreadyRunning {
            prefix: opts.prefix.clone(),
            service: ServiceKind::Control,
            port: PortKind::Server,
        };
        let servers = |s: &ReqResFactory<_, _, _, _, _>| s.dynamic_config().number_of_servers();
        if servers(&service) > 0 {
            return Err(already());
        }
        let server = service.server_builder().create().map_err(|e| match e {
            ServerCreateError::ExceedsMaxSupportedServers => already(),
            e => port_error(ServiceKind::Control, PortKind::Server, e),
        })?;
        if servers(&service) > 1 {
            return Err(already());
        }
        Ok(Self {
            server,
            service,
            _node: setup.node,
        })
    }

    /// The next request, if one is waiting; answer it with
    /// [`ControlCall::answer`], now or later (the client waits). Never
    /// blocks.
    pub fn receive(&mut self) -> Result<Option<ControlCall>, IoError> {
        let active = self.server.receive().map_err(|source| IoError::Receive {
            service: ServiceKind::Control,
            source,
        })?;
        Ok(active.map(|active| ControlCall { active }))
    }

    /// Answers every pending request (at most 32 per call) with `handler`
    /// and returns how many were answered. Never blocks.
    pub fn poll<F>(&mut self, mut handler: F) -> Result<usize, IoError>
    where
        F: FnMut(&ControlRequest) -> ControlResponse,
    {
        let mut answered = 0;
        while answered < MAX_REQUESTS_PER_POLL {
            let Some(active) = self.server.receive().map_err(|source| IoError::Receive {
                service: ServiceKind::Control,
                source,
            })?
            else {
                break;
            };
            let response = handler(active.payload());
            active.send_copy(response).map_err(|source| IoError::Send {
                service: ServiceKind::Control,
                source,
            })?;
            answered += 1;
        }
        Ok(answered)
    }

    /// How many control clients (CLI invocations) are connected.
    pub fn clients(&self) -> usize {
        self.service.dynamic_config().number_of_clients()
    }
}

/// One received control request, to be answered once.
pub struct ControlCall {
    active: ActiveRequest<ipc::Service, ControlRequest, (), ControlResponse, ()>,
}

impl ControlCall {
    /// The request.
    pub fn request(&self) -> &ControlRequest {
        self.active.payload()
    }

    /// Whether the client is still waiting for the answer.
    pub fn client_waiting(&self) -> bool {
        self.active.is_connected()
    }

    /// Sends the answer (a client that gave up is not an error).
    pub fn answer(self, response: ControlResponse) -> Result<(), IoError> {
        if !self.active.is_connected() {
            return Ok(());
        }
        self.active
            .send_copy(response)
            .map_err(|source| IoError::Send {
                service: ServiceKind::Control,
                source,
            })
    }
}

/// Sends operator requests to `<p>/control` (CLI side).
pub struct ControlClient {
    client: Client<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    _service: ReqResFactory<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    _node: Node<ipc::Service>,
    prefix: String,
}

impl ControlClient {
    /// Opens `<p>/control`; [`IoError::NotRunning`] if no controller
    /// created it.
    pub fn open(opts: &IpcOptions) -> Result<Self, IoError> {
        let setup = Setup::<ipc::Service>::new(opts, "flexlink-cli")?;
        let name = setup.service_name(ServiceKind::Control)?;
        let not_running = || IoError::NotRunning {
            prefix: opts.prefix.clone(),
            service: ServiceKind::Control,
        };
        let service = setup
            .node
            .service_builder(&name)
            .request_response::<ControlRequest, ControlResponse>()
            .open()
            .map_err(|e| match e {
                RequestResponseOpenError::DoesNotExist => not_running(),
                e => setup.open_error(ServiceKind::Control, e),
            })?;
        let client = service
            .client_builder()
            .create()
            .map_err(|e| port_error(ServiceKind::Control, PortKind::Client, e))?;
        Ok(Self {
            client,
            _service: service,
            _node: setup.node,
            prefix: opts.prefix.clone(),
        })
    }

    /// Sends `req` with its deadline set `timeout` from now
    /// ([`ControlRequest::deadline_ns`], `CLOCK_MONOTONIC`: the controller
    /// decides before it or never applies the request) and waits for the
    /// answer until [`ANSWER_GRACE`] past the deadline; the controller
    /// answers by then, with [`crate::protocol::outcome::EXPIRED`] if its
    /// loop did not reach the request in time.
    /// [`IoError::NotRunning`] if no server took the request, or it closed
    /// the request unanswered; [`IoError::Timeout`] if no answer came: the
    /// outcome is then unknown (the controller may have applied the
    /// request before the deadline).
    pub fn request(
        &mut self,
        req: &ControlRequest,
        timeout: Duration,
    ) -> Result<ControlResponse, IoError> {
        let not_running = || IoError::NotRunning {
            prefix: self.prefix.clone(),
            service: ServiceKind::Control,
        };
        let mut req = *req;
        let window = u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX).max(1);
        req.deadline_ns = now_ns().saturating_add(window);
        let timeout = timeout.saturating_add(ANSWER_GRACE);
        let pending = self
            .client
            .send_copy(req)
            .map_err(|source| IoError::Request {
                service: ServiceKind::Control,
                source,
            })?;
        if pending.number_of_server_connections() == 0 {
            return Err(not_running());
        }
        let start = Instant::now();
        loop {
            let connected = pending.is_connected();
            if let Some(response) = pending.receive().map_err(|source| IoError::Receive {
                service: ServiceKind::Control,
                source,
            })? {
                return Ok(*response.payload());
            }
            if !connected {
                return Err(not_running());
            }
            if start.elapsed() >= timeout {
                return Err(IoError::Timeout {
                    service: ServiceKind::Control,
                    waited: timeout,
                });
            }
            std::thread::sleep(POLL_INTERVAL);
        }
    }
}
