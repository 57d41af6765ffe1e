//! What goes wrong while opening or using the flexlink services, and on
//! which service and port.

use core::fmt;
use core::time::Duration;
use std::path::PathBuf;

use crate::PrefixError;
use crate::domain::DomainError;

/// Which of the four flexlink services an error concerns (see
/// [`crate::ServiceNames`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ServiceKind {
    /// `<prefix>/measurement`, plant → controller.
    Measurement,
    /// `<prefix>/command`, controller → plant.
    Command,
    /// `<prefix>/status`, controller → anyone.
    Status,
    /// `<prefix>/control`, operator ↔ controller (request-response).
    Control,
}

impl ServiceKind {
    /// The service-name suffix after `<prefix>/`.
    pub fn suffix(self) -> &'static str {
        match self {
            Self::Measurement => "measurement",
            Self::Command => "command",
            Self::Status => "status",
            Self::Control => "control",
        }
    }
}

impl fmt::Display for ServiceKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.suffix())
    }
}

/// The kind of port an error concerns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PortKind {
    /// A publish-subscribe publisher.
    Publisher,
    /// A publish-subscribe subscriber.
    Subscriber,
    /// A request-response server.
    Server,
    /// A request-response client.
    Client,
}

impl fmt::Display for PortKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Publisher => "publisher",
            Self::Subscriber => "subscriber",
            Self::Server => "server",
            Self::Client => "client",
        })
    }
}

/// What went wrong in the I/O layer, and on which service.
///
/// The variants raised on the hot paths ([`IoError::Loan`],
/// [`IoError::Send`], [`IoError::Receive`]) hold only `Copy` data, so
/// building one never allocates. The others come from construction or from
/// the non-RT operator services and may carry text.
#[derive(Debug, Clone, PartialEq)]
pub enum IoError {
    /// The service-name prefix was refused.
    InvalidPrefix {
        /// The prefix as given.
        prefix: String,
        /// Which rule it broke.
        reason: PrefixError,
    },
    /// The iceoryx2 configuration file was refused
    /// ([`crate::domain::load_file`]).
    IceoryxConfig {
        /// The file named in [`super::IpcOptions::iceoryx_config`].
        path: PathBuf,
        /// What is wrong with it ([`crate::domain::ConfigProblem`]).
        reason: String,
    },
    /// The user's private iceoryx2 domain could not be set up
    /// ([`crate::domain`]).
    Domain(DomainError),
    /// The iceoryx2 node could not be created.
    Node {
        /// What iceoryx2 reported.
        reason: String,
    },
    /// A service could not be opened or created.
    OpenService {
        /// Which service.
        service: ServiceKind,
        /// Its full name, `<prefix>/<service>`.
        name: String,
        /// What iceoryx2 reported.
        reason: String,
    },
    /// A port could not be created on a service.
    CreatePort {
        /// Which service.
        service: ServiceKind,
        /// Which kind of port.
        port: PortKind,
        /// What iceoryx2 reported.
        reason: String,
    },
    /// Another live process already holds the single-instance role (the
    /// one controller, the one plant, the one control server) on this
    /// prefix.
    AlreadyRunning {
        /// The service-name prefix in use.
        prefix: String,
        /// The service whose single port is taken.
        service: ServiceKind,
        /// The port kind of which only one may exist.
        port: PortKind,
    },
    /// The operator services of a controller were not found: no controller
    /// runs on this prefix.
    NotRunning {
        /// The service-name prefix looked at.
        prefix: String,
        /// The service that was missing or had no server.
        service: ServiceKind,
    },
    /// Every subscriber slot of a service is taken (e.g. too many
    /// `flexlink status --watch` at once).
    NoSubscriberSlot {
        /// The service-name prefix.
        prefix: String,
        /// The service.
        service: ServiceKind,
        /// How many subscribers the service allows.
        limit: usize,
    },
    /// No answer came within the timeout.
    Timeout {
        /// The service waited on.
        service: ServiceKind,
        /// How long was waited.
        waited: Duration,
    },
    /// Loaning a shared-memory sample failed (hot path).
    Loan {
        /// The service published on.
        service: ServiceKind,
        /// What iceoryx2 reported.
        source: iceoryx2::port::LoanError,
    },
    /// Sending a sample failed (hot path).
    Send {
        /// The service published on.
        service: ServiceKind,
        /// What iceoryx2 reported.
        source: iceoryx2::port::SendError,
    },
    /// Receiving a sample failed (hot path).
    Receive {
        /// The service read from.
        service: ServiceKind,
        /// What iceoryx2 reported.
        source: iceoryx2::port::ReceiveError,
    },
    /// Sending a control request failed.
    Request {
        /// The service the request went to.
        service: ServiceKind,
        /// What iceoryx2 reported.
        source: iceoryx2::port::client::RequestSendError,
    },
}

impl fmt::Display for IoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidPrefix { prefix, reason } => {
                write!(f, "ipc.prefix {prefix:?} refused: {reason}")
            }
            Self::IceoryxConfig { path, reason } => {
                write!(f, "iceoryx2 config {}: {reason}", path.display())
            }
            Self::Domain(e) => write!(f, "{e}"),
            Self::Node { reason } => write!(f, "cannot create the iceoryx2 node: {reason}"),
            Self::OpenService {
                service,
                name,
                reason,
            } => write!(
                f,
                "cannot open or create the {service} service {name:?}: {reason}"
            ),
            Self::CreatePort {
                service,
                port,
                reason,
            } => write!(f, "cannot create the {service} {port}: {reason}"),
            Self::AlreadyRunning {
                prefix,
                service,
                port,
            } => write!(
                f,
                "another process already holds the {port} of {prefix}/{service} \
                 (expected none, found one): only one may run per prefix; stop it or choose \
                 another ipc.prefix"
            ),
            Self::NotRunning { prefix, service } => write!(
                f,
                "no flexlink controller answers on {prefix}/{service}: expected a running \
                 flexlinkd with ipc.prefix = {prefix:?}"
            ),
            Self::NoSubscriberSlot {
                prefix,
                service,
                limit,
            } => write!(
                f,
                "all {limit} subscriber slots of {prefix}/{service} are taken (expected a free \
                 one): other watchers (`flexlink status --watch`, monitors) hold them; close one \
                 and try again"
            ),
            Self::Timeout { service, waited } => write!(
                f,
                "no answer on the {service} service within {} ms",
                waited.as_millis()
            ),
            Self::Loan { service, source } => {
                write!(f, "cannot loan a {service} sample: {source}")
            }
            Self::Send { service, source } => {
                write!(f, "cannot send a {service} sample: {source}")
            }
            Self::Receive { service, source } => {
                write!(f, "cannot receive a {service} sample: {source}")
            }
            Self::Request { service, source } => {
                write!(f, "cannot send a {service} request: {source}")
            }
        }
    }
}

impl std::error::Error for IoError {}

impl From<DomainError> for IoError {
    fn from(e: DomainError) -> Self {
        match e {
            DomainError::Config { path, problem } => Self::IceoryxConfig {
                path,
                reason: problem.to_string(),
            },
            e => Self::Domain(e),
        }
    }
}
