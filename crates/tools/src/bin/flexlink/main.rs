//! `flexlink`: the operator and engineering CLI.
//!
//! Every subcommand prints its result on stdout (a table, or one JSON object
//! with `--json`) and logs on stderr. Exit codes: 0 success, 1 a runtime
//! failure (including an operator request that expired unapplied: nothing
//! changed), 2 bad input (config, arguments, a refused request: nothing
//! changed), 3 the outcome of an operator request is unknown (check with
//! `flexlink get`), 4 `flexlink demo` ran, but at least one of its cases
//! was refused at start-up (its table or JSON says which, and why), 5
//! `flexlink identify`'s fit failed its quality gate (low coherence, a
//! large residual, too few periods: nothing written), 130 interrupted
//! (Ctrl-C).

mod analyze;
mod bench;
mod check_driver;
mod demo;
mod design;
mod identify;
mod modes;
mod ops;
mod procs;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use flexlink::protocol::request_kind;

/// flexlink: impact control of a flexible-link manipulator.
#[derive(Parser)]
#[command(name = "flexlink", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the impact scenario for three controllers (without structural control, paper, flexlink) over iceoryx2.
    Demo(demo::DemoArgs),
    /// Off-line analyses (joint-damping: the paper's Fig. 3).
    Analyze(analyze::AnalyzeArgs),
    /// Print the open-loop modes of the configured link.
    Modes(modes::ModesArgs),
    /// Fit the link's physical parameters to an identification recording and write the identified config.
    Identify(identify::IdentifyArgs),
    /// Synthesise a profile's gains (flexlink: robust rate feedback; paper: G1, G2 by §3.2) and write a gains file.
    Design(design::DesignArgs),
    /// Print the controller's status (mode, rate, latency, faults).
    Status(ops::StatusArgs),
    /// Idle/Stopped → Approach.
    Start(ops::Target),
    /// Any mode → Stopped, outputs safe.
    Stop(ops::Target),
    /// Fault/Stopped → Idle, clears latched faults.
    Reset(ops::Target),
    /// Idle/Stopped → Identify: run the identification experiment ([identify]) on a running flexlinkd; it ends in Stopped (record it with flexlinkd --record).
    IdentifyRun(ops::Target),
    /// Change live parameters, all at once or none: f_d=<N>, kpf=<->, structural=on|off.
    Set(ops::SetArgs),
    /// Print the live parameters.
    Get(ops::Target),
    /// Export a recording (MCAP) as CSV.
    Export(ops::ExportArgs),
    /// Write figures and report.md from one or two recordings.
    Report(ops::ReportArgs),
    /// Measure the RT loop (beside cyclictest), the iceoryx2 round trip and the laws.
    Bench(bench::BenchArgs),
    /// Check a running driver against docs/protocol.md (stands in for the controller).
    CheckDriver(check_driver::CheckArgs),
    /// Print the iceoryx2 config file this user's flexlink processes share by default.
    IpcConfig,
}

/// A CLI failure with its exit code.
pub struct Failure {
    /// 2 for bad input, 3 for an unknown outcome, 4 for a demo with a
    /// refused case, 130 for an interruption, 1 otherwise.
    pub code: u8,
    /// What went wrong (names the key or argument).
    pub message: String,
}

impl Failure {
    /// Bad input: exit code 2.
    pub fn input(message: impl std::fmt::Display) -> Self {
        Self {
            code: 2,
            message: message.to_string(),
        }
    }
    /// A runtime failure: exit code 1.
    pub fn runtime(message: impl std::fmt::Display) -> Self {
        Self {
            code: 1,
            message: message.to_string(),
        }
    }
    /// An operator request whose outcome is unknown: exit code 3.
    pub fn unknown(message: impl std::fmt::Display) -> Self {
        Self {
            code: 3,
            message: message.to_string(),
        }
    }
}

/// Loads the configuration (embedded default without `--config`).
pub fn load_config(path: Option<&PathBuf>) -> Result<flexlink_model::config::Loaded, Failure> {
    flexlink_model::config::Config::load(path.map(PathBuf::as_path)).map_err(|e| {
        let source = path.map_or("embedded default config".to_string(), |p| {
            p.display().to_string()
        });
        Failure::input(format!("invalid configuration ({source}):\n{e}"))
    })
}

/// `flexlink ipc-config`: the iceoryx2 config every flexlink process of this
/// user loads without `--iceoryx-config` (set up on first use); a driver in
/// another language loads the same file.
fn ipc_config() -> Result<(), Failure> {
    let source = flexlink::protocol::domain::resolve(None).map_err(Failure::runtime)?;
    println!("{}", source.path().display());
    Ok(())
}

fn main() -> ExitCode {
    // A closed pipe (`flexlink … | head`) ends the process quietly, as it
    // does for any Unix tool, instead of panicking in println!.
    // SAFETY: restoring the default disposition of one signal at start-up,
    // before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    flexlink::logging::init("info");
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(a) => demo::run(&a),
        Command::Analyze(a) => analyze::run(&a),
        Command::Modes(a) => modes::run(&a),
        Command::Identify(a) => identify::run(&a),
        Command::Design(a) => design::run(&a),
        Command::Status(a) => ops::status(&a),
        Command::Start(t) => ops::operator(&t, request_kind::START),
        Command::Stop(t) => ops::operator(&t, request_kind::STOP),
        Command::Reset(t) => ops::operator(&t, request_kind::RESET),
        Command::IdentifyRun(t) => ops::operator(&t, request_kind::IDENTIFY),
        Command::Set(a) => ops::set(&a),
        Command::Get(t) => ops::get(&t),
        Command::Export(a) => ops::export(&a),
        Command::Report(a) => ops::report(&a),
        Command::Bench(a) => bench::run(&a),
        Command::CheckDriver(a) => check_driver::run(&a),
        Command::IpcConfig => ipc_config(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("error: {}", f.message);
            ExitCode::from(f.code)
        }
    }
}
