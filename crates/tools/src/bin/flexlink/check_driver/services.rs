//! §1: the services as the driver created or opened them, read from the
//! iceoryx2 domain before the checker attaches, and the single-instance
//! duty.

use std::process::{Command as Process, Stdio};
use std::time::{Duration, Instant};

use flexlink::io::ipc::{IpcOptions, MAX_SUBSCRIBERS, SAMPLE_BUFFER};
use flexlink::protocol::domain::Source;
use flexlink::protocol::{Command, Measurement};
use iceoryx2::config::Config;
use iceoryx2::prelude::*;

use iceoryx2::service::static_config::StaticConfig;
use iceoryx2::service::static_config::message_type_details::{TypeDetail, TypeVariant};

use super::{Expect, Report};

/// A type as iceoryx2 records it.
fn describe(t: &TypeDetail) -> String {
    format!(
        "{} ({} B, align {}, {:?})",
        t.type_name(),
        t.size(),
        t.alignment(),
        t.variant()
    )
}

/// What the controller requires of a payload type `T`: its name, size and
/// alignment, fixed size, and no user header (Rust `()`: "()", 0 B, 1).
fn type_rule<T: ZeroCopySend>() -> (String, String, usize, usize) {
    // SAFETY: `type_name` only returns the static name set by the derive.
    let name = unsafe { <T as ZeroCopySend>::type_name() }.to_string();
    let size = core::mem::size_of::<T>();
    let align = core::mem::align_of::<T>();
    (
        format!(
            "payload {name} ({size} B, align {align}, FixedSize); user header () (0 B, align 1)"
        ),
        name,
        size,
        align,
    )
}

fn type_ok<T: ZeroCopySend>(s: &StaticConfig) -> bool {
    let (_, name, size, align) = type_rule::<T>();
    let d = s.publish_subscribe().message_type_details();
    let header = d.user_header.type_name().to_string();
    d.payload.type_name().to_string() == name
        && d.payload.size() == size
        && d.payload.alignment() == align
        && d.payload.variant() == TypeVariant::FixedSize
        && header == "()"
        && d.user_header.size() == 0
        && d.user_header.alignment() == 1
}

/// The QoS a controller's `open_or_create` accepts (docs/protocol.md §1):
/// iceoryx2 refuses an existing service that offers less than it asks.
fn qos(s: &StaticConfig) -> (bool, String) {
    let p = s.publish_subscribe();
    let ok = p.max_publishers() >= 1
        && p.max_subscribers() >= MAX_SUBSCRIBERS
        && p.subscriber_max_buffer_size() >= SAMPLE_BUFFER
        && p.has_safe_overflow();
    (
        ok,
        format!(
            "max_publishers {}, max_subscribers {}, subscriber buffer {}, history {}, safe overflow {}",
            p.max_publishers(),
            p.max_subscribers(),
            p.subscriber_max_buffer_size(),
            p.history_size(),
            if p.has_safe_overflow() { "on" } else { "off" }
        ),
    )
}

const QOS_RULE: &str = "max_publishers >= 1 (iceoryx2's default 2 is accepted), max_subscribers >= 8, \
                        subscriber buffer >= 2, safe overflow on";

fn details(config: &Config, name: &str) -> Option<StaticConfig> {
    let name = ServiceName::new(name).ok()?;
    ipc::Service::details(&name, config, MessagingPattern::PublishSubscribe)
        .ok()
        .flatten()
        .map(|d| d.static_details)
}

/// The names of the publish-subscribe services in the domain that end in
/// `/measurement`: a hint when the prefix is wrong.
fn measurement_services(config: &Config) -> Vec<String> {
    let mut names = Vec::new();
    let _ = ipc::Service::list(config, |d| {
        let n = d.static_details.name().to_string();
        if n.ends_with("/measurement") {
            names.push(n);
        }
        CallbackProgression::Continue
    });
    names.sort();
    names
}

/// Checks §1 and says whether a session can follow (the measurement
/// service exists with the right type).
pub fn check(
    report: &mut Report,
    opts: &IpcOptions,
    config: &Config,
    source: &Source,
    _expect: &Expect,
) -> bool {
    let p = &opts.prefix;
    let m_name = format!("{p}/measurement");
    let c_name = format!("{p}/command");
    let Some(m) = details(config, &m_name) else {
        let others = measurement_services(config);
        let seen = if others.is_empty() {
            "no flexlink service at all there".to_string()
        } else {
            let mut shown: Vec<_> = others
                .iter()
                .take(8)
                .map(|n| n.trim_end_matches("/measurement"))
                .collect();
            if others.len() > shown.len() {
                shown.push("…");
            }
            format!("prefixes seen there: {}", shown.join(", "))
        };
        let hint = format!(
            "in the domain of {source} ({seen}): the driver must serve this prefix and load the \
             same iceoryx2 config (root path and prefix) as the controller"
        );
        report.check(
            "service.measurement",
            "§1",
            false,
            format!("{m_name:?} not found; {hint}"),
            format!("{m_name:?} created by the driver"),
        );
        return false;
    };
    report.check(
        "service.measurement",
        "§1",
        true,
        format!("{m_name:?} found"),
        format!("{m_name:?} created by the driver"),
    );
    let (rule, ..) = type_rule::<Measurement>();
    let m_type = type_ok::<Measurement>(&m);
    report.check(
        "type.measurement",
        "§1",
        m_type,
        format!(
            "payload {}; user header {}",
            describe(&m.publish_subscribe().message_type_details().payload),
            describe(&m.publish_subscribe().message_type_details().user_header)
        ),
        rule,
    );
    let (ok, text) = qos(&m);
    report.check("qos.measurement", "§1", ok, text, QOS_RULE);
    let c = details(config, &c_name);
    match &c {
        None => report.check(
            "service.command",
            "§1",
            false,
            format!("{c_name:?} not found: the driver subscribes to no commands"),
            format!("{c_name:?} opened or created by the driver, with a subscriber (§10.2)"),
        ),
        Some(c) => {
            report.check(
                "service.command",
                "§1",
                true,
                format!("{c_name:?} found"),
                format!("{c_name:?} opened or created by the driver, with a subscriber (§10.2)"),
            );
            let (rule, ..) = type_rule::<Command>();
            report.check(
                "type.command",
                "§1",
                type_ok::<Command>(c),
                format!(
                    "payload {}; user header {}",
                    describe(&c.publish_subscribe().message_type_details().payload),
                    describe(&c.publish_subscribe().message_type_details().user_header)
                ),
                rule,
            );
            let (ok, text) = qos(c);
            report.check("qos.command", "§1", ok, text, QOS_RULE);
        }
    }
    if !m_type {
        return false;
    }
    // Who is attached: one measurement publisher, a command subscriber.
    match ports(opts, config) {
        Some((publishers, subscribers)) => {
            report.check(
                "single_instance.publishers",
                "§1",
                publishers == 1,
                format!("{publishers} live publisher(s) on {m_name:?}"),
                "exactly 1 (one driver per prefix)",
            );
            report.check(
                "ports.command_subscriber",
                "§10",
                subscribers >= 1,
                format!("{subscribers} subscriber(s) on {c_name:?} before the checker attached"),
                "at least 1 (the driver's)",
            );
        }
        None => report.skip(
            "single_instance.publishers",
            "§1",
            "cannot open the services to count their ports",
            "exactly 1",
        ),
    }
    true
}

/// (measurement publishers, command subscribers), from a node of the
/// checker's own that only looks.
fn ports(opts: &IpcOptions, config: &Config) -> Option<(usize, usize)> {
    let node = NodeBuilder::new()
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .ok()?;
    let m = node
        .service_builder(&ServiceName::new(&format!("{}/measurement", opts.prefix)).ok()?)
        .publish_subscribe::<Measurement>()
        .open()
        .ok()?;
    let subscribers = ServiceName::new(&format!("{}/command", opts.prefix))
        .ok()
        .and_then(|n| {
            node.service_builder(&n)
                .publish_subscribe::<Command>()
                .open()
                .ok()
        })
        .map_or(0, |c| c.dynamic_config().number_of_subscribers());
    Some((m.dynamic_config().number_of_publishers(), subscribers))
}

/// The pid of the process whose node holds the one measurement publisher
/// (iceoryx2 keeps it in the node id), for the SIGTERM trial.
pub fn driver_pid(opts: &IpcOptions, config: &Config) -> Result<u32, String> {
    let node = NodeBuilder::new()
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| format!("cannot create a node: {e:?}"))?;
    let name = ServiceName::new(&format!("{}/measurement", opts.prefix))
        .map_err(|e| format!("service name: {e:?}"))?;
    let m = node
        .service_builder(&name)
        .publish_subscribe::<Measurement>()
        .open()
        .map_err(|e| format!("cannot open {name}: {e:?}"))?;
    let mut pids = Vec::new();
    m.dynamic_config().list_publishers(|d| {
        pids.push(d.node_id.pid::<ipc::Service>().map(|p| p.value()));
        CallbackProgression::Continue
    });
    match pids.as_slice() {
        [Ok(pid)] => u32::try_from(*pid).map_err(|_| format!("pid {pid} out of range")),
        [Err(e)] => Err(format!("the publisher's node has no pid: {e:?}")),
        [] => Err("no measurement publisher".into()),
        more => Err(format!("{} measurement publishers", more.len())),
    }
}

/// Ends every process in the group `pgid` (the second copy and whatever
/// it started): SIGTERM, then SIGKILL after `grace`.
fn kill_group(pgid: libc::pid_t, grace: Duration) {
    // SAFETY: killpg(2) on the group this checker created for the child;
    // signal 0 only asks whether any member is left.
    unsafe {
        if libc::killpg(pgid, libc::SIGTERM) != 0 {
            return; // nothing left in the group
        }
        let start = Instant::now();
        while start.elapsed() < grace {
            if libc::killpg(pgid, 0) != 0 {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        libc::killpg(pgid, libc::SIGKILL);
    }
}

/// Starts `cmd` (a second copy of the driver) and requires it to refuse:
/// exit non-zero within `timeout` while the first keeps its role. The
/// command runs in a process group of its own, and the whole group is
/// ended afterwards: a copy that did not refuse (or anything `cmd` left
/// in the background) is never left running.
pub fn second_instance(
    report: &mut Report,
    opts: &IpcOptions,
    config: &Config,
    cmd: &str,
    timeout: Duration,
) {
    use std::os::unix::process::CommandExt;
    let expected = "the second copy exits non-zero; the first stays the one publisher";
    let child = Process::new("sh")
        .arg("-c")
        .arg(cmd)
        .process_group(0)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn();
    let mut child = match child {
        Ok(c) => c,
        Err(e) => {
            report.check(
                "single_instance.second",
                "§1",
                false,
                format!("cannot start {cmd:?}: {e}"),
                expected,
            );
            return;
        }
    };
    let pgid = libc::pid_t::try_from(child.id()).unwrap_or(0);
    let start = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break Some(s),
            Ok(None) if start.elapsed() < timeout => std::thread::sleep(Duration::from_millis(20)),
            _ => break None,
        }
    };
    // Whatever happened, nothing of the second copy stays.
    if pgid > 0 {
        kill_group(pgid, Duration::from_secs(2));
    }
    let Some(status) = status else {
        let _ = child.kill();
        let _ = child.wait();
        report.check(
            "single_instance.second",
            "§1",
            false,
            format!(
                "the second copy still ran after {} s (its process group was ended)",
                timeout.as_secs()
            ),
            expected,
        );
        return;
    };
    let mut stderr = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut stderr);
    }
    let line = stderr
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .trim()
        .chars()
        .take(120)
        .collect::<String>();
    let publishers = ports(opts, config).map_or(0, |(p, _)| p);
    report.check(
        "single_instance.second",
        "§1",
        !status.success() && publishers == 1,
        format!("second copy exited with {status}, {publishers} publisher(s) after: {line:?}"),
        expected,
    );
}
