//! A whole flexlink driver on the kit, with fake hardware: a rigid joint
//! (inertia J, viscous damping B) that a torque drives onto a damped spring
//! surface, a force sensor on the surface, and piezo sensors that see a
//! little of the force. Replace `FakeBench` by your amplifiers, drive and
//! sensors; the kit keeps the rest of docs/protocol.md. (The Python driver
//! in examples/python-driver/ fakes the same bench.)
//!
//! ```sh
//! cargo run --release -p flexlink-driver --example fake_hardware -- --prefix demo --lockstep &
//! cargo run --release --bin flexlinkd -- --prefix demo --lockstep --duration 3
//! ```
//!
//! Options: --prefix P (default flexlink), --lockstep | --realtime (default),
//! --rate HZ (default 10000, the controller's control.rate_hz), --channels N
//! (default 4), --watchdog-timeout S (default 0.005), --iceoryx-config FILE,
//! --priority N (SCHED_FIFO priority of the loop thread, 1..=99; default 0,
//! a normal thread; a refusal is a warning).
//!
//! **In your own crate** this file builds with the kit as its only
//! dependency (it re-exports the wire types, `tracing` and a logging
//! set-up). `examples/driver-template/` in the repository is such a crate,
//! ready to copy; or add to your `Cargo.toml`
//!
//! ```toml
//! [dependencies]
//! flexlink-driver = { path = "/path/to/flexlink/crates/driver" }
//! # or from git: { git = "<the flexlink repository>", package = "flexlink-driver" }
//! ```
//!
//! and copy this file to `src/main.rs`.

use flexlink_driver::{
    Command, Driver, DriverConfig, Hardware, MAX_CHANNELS, Measurement, Pacing, RtSetup, Tick,
    plant_status, tracing,
};

/// The fake bench: a rigid joint on a damped spring surface (SI units).
struct FakeBench {
    channels: u32,
    theta: f64,                // joint angle [rad], + towards the surface
    theta_dot: f64,            // joint rate [rad/s]
    torque: f64,               // applied torque [N·m]
    v_pa: [f64; MAX_CHANNELS], // applied piezo voltages [V]
}

const INERTIA: f64 = 0.185; // joint + link + tip, J [kg·m²]
const DAMPING: f64 = 0.1; // joint damping B [N·m·s/rad]
const LEVER: f64 = 0.5; // joint axis to tip, r_h + L [m]
const SURFACE: f64 = 0.05; // surface position as tip displacement [m]
const STIFFNESS: f64 = 2000.0; // fake surface stiffness [N/m]
const SURFACE_DAMPING: f64 = 50.0; // fake surface damping [N·s/m]
const TORQUE_LIMIT: f64 = 5.0; // the drive's limit [N·m]
const VOLTAGE_LIMIT: f64 = 200.0; // the amplifiers' limit [V]

impl FakeBench {
    /// The contact force [N], + in compression.
    fn force(&self) -> f64 {
        let y = LEVER * self.theta;
        if y <= SURFACE {
            return 0.0;
        }
        (STIFFNESS * (y - SURFACE) + SURFACE_DAMPING * LEVER * self.theta_dot).max(0.0)
    }
}

impl Hardware for FakeBench {
    type Error = std::convert::Infallible;

    fn channels(&self) -> u32 {
        self.channels
    }

    fn apply(&mut self, cmd: &Command) -> Result<(), Self::Error> {
        self.torque = cmd.torque.clamp(-TORQUE_LIMIT, TORQUE_LIMIT);
        let n = (cmd.channels.min(self.channels)) as usize;
        self.v_pa = [0.0; MAX_CHANNELS];
        for (out, v) in self.v_pa.iter_mut().zip(&cmd.v_pa[..n]) {
            *out = v.clamp(-VOLTAGE_LIMIT, VOLTAGE_LIMIT);
        }
        Ok(())
    }

    fn safe_state(&mut self) -> Result<(), Self::Error> {
        self.torque = 0.0;
        self.v_pa = [0.0; MAX_CHANNELS];
        Ok(())
    }

    fn read(&mut self, tick: &Tick, m: &mut Measurement) -> Result<(), Self::Error> {
        // "Real" hardware moves on its own; the fake one is integrated
        // over the periods since the last read (semi-implicit Euler).
        let dt = tick.period_ns as f64 * 1e-9;
        for _ in 0..tick.periods {
            let accel = (self.torque - DAMPING * self.theta_dot - LEVER * self.force()) / INERTIA;
            self.theta_dot += accel * dt;
            self.theta += self.theta_dot * dt;
        }
        m.theta = self.theta;
        m.theta_dot = self.theta_dot;
        m.force = self.force();
        for v in &mut m.v_ps[..self.channels as usize] {
            *v = 1e-3 * m.force; // a sensor plate that sees a little bending
        }
        // What the drive and the amplifiers report applying (here: what the
        // fake bench applies; on hardware, the drive's current and the
        // amplifiers' monitor outputs, never the command).
        m.readback_torque = self.torque;
        m.readback_v_pa = self.v_pa;
        m.status = plant_status::SIMULATED | plant_status::READBACK_VALID; // no ground truth
        Ok(())
    }
}

fn main() -> std::process::ExitCode {
    flexlink_driver::logging::init("info");
    let (mut prefix, mut pacing, mut rate, mut channels, mut timeout, mut iox) = (
        "flexlink".to_string(),
        Pacing::Realtime,
        10_000.0,
        4,
        0.005,
        None,
    );
    let mut priority = 0;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().unwrap_or_default();
        match a.as_str() {
            "--prefix" => prefix = value(),
            "--lockstep" => pacing = Pacing::Lockstep,
            "--realtime" => pacing = Pacing::Realtime,
            "--rate" => rate = value().parse().unwrap_or(f64::NAN),
            "--channels" => channels = value().parse().unwrap_or(u32::MAX),
            "--watchdog-timeout" => timeout = value().parse().unwrap_or(f64::NAN),
            "--iceoryx-config" => iox = Some(value().into()),
            "--priority" => priority = value().parse().unwrap_or(-1),
            other => return fail(2, &format!("unknown argument {other:?}")),
        }
    }
    if channels as usize > MAX_CHANNELS {
        return fail(2, &format!("--channels: expected 0..={MAX_CHANNELS}"));
    }
    let config = match DriverConfig::new(&prefix, pacing, rate, timeout) {
        Ok(c) => c.with_iceoryx_config(iox).with_rt(RtSetup {
            priority,
            lock_memory: priority > 0,
            ..RtSetup::default()
        }),
        Err(e) => return fail(2, &e.to_string()),
    };
    let mut driver = match Driver::open(config, "fake-hardware") {
        Ok(d) => d,
        Err(e) => return fail(1, &e.to_string()),
    };
    let (theta, theta_dot, torque, v_pa) = (0.0, 0.0, 0.0, [0.0; MAX_CHANNELS]);
    let mut bench = FakeBench {
        channels,
        theta,
        theta_dot,
        torque,
        v_pa,
    };
    tracing::info!("fake hardware on {prefix:?}, {pacing:?} at {rate} Hz, {channels} channels");
    match driver.run(&mut bench) {
        Ok(s) => tracing::info!("stopped, outputs safe: {s:?}"),
        Err(e) => return fail(1, &e.to_string()),
    }
    std::process::ExitCode::SUCCESS
}

fn fail(code: u8, msg: &str) -> std::process::ExitCode {
    eprintln!("fake_hardware: error: {msg}");
    std::process::ExitCode::from(code)
}
