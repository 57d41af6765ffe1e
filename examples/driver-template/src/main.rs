//! A flexlink driver to start from: implement [`Hardware`] for your rig and
//! the kit (`flexlink-driver`) keeps the rest of docs/protocol.md: pacing,
//! the < 10 ms watchdog, the single-instance check, seq and stamps, the
//! status flags, safe outputs on SIGTERM, and the real-time set-up.
//!
//! As shipped, `Rig` simulates a rigid arm pressed onto a spring (the
//! repository's `fake_hardware` example, shortened), so the template runs
//! and passes `flexlink check-driver` before you change a line. Replace the
//! three bodies marked `YOUR HARDWARE` with your amplifier, drive and
//! sensor SDK calls, and delete the simulation.
//!
//! ```sh
//! cargo run --release -- --prefix bench --lockstep &
//! flexlink check-driver --prefix bench --lockstep
//! ```
//!
//! Options: --prefix P (default flexlink), --lockstep | --realtime
//! (default), --rate HZ (default 10000, the controller's control.rate_hz),
//! --priority N (SCHED_FIFO priority, default 0: a normal thread; 79 on a
//! lab PC, one below flexlinkd's), --cpu N (pin the loop thread).

use std::process::ExitCode;

use flexlink_driver::{
    Command, Driver, DriverConfig, Hardware, MAX_CHANNELS, Measurement, Pacing, RtSetup, Tick,
    plant_status, tracing,
};

/// Piezo channels of the rig; must equal the controller's configured count.
const CHANNELS: u32 = 4;
/// The drive's torque limit [N·m] and the amplifiers' voltage limit [V].
const TORQUE_LIMIT: f64 = 5.0;
const VOLTAGE_LIMIT: f64 = 200.0;

/// The rig. Sign conventions (docs/protocol.md): θ and the torque are +
/// towards the surface, the force + in compression. SI units.
#[derive(Default)]
struct Rig {
    torque: f64,               // the torque applied now [N·m]
    v_pa: [f64; MAX_CHANNELS], // the plate voltages applied now [V]
    theta: f64,                // simulation only: joint angle [rad]
    theta_dot: f64,            // simulation only: joint rate [rad/s]
}

impl Rig {
    /// Simulation only: a spring surface 50 mm from the start, at 0.5 m.
    fn force(&self) -> f64 {
        let y = 0.5 * self.theta - 0.05;
        if y > 0.0 {
            (2000.0 * y + 25.0 * self.theta_dot).max(0.0)
        } else {
            0.0
        }
    }
}

impl Hardware for Rig {
    type Error = std::io::Error; // what your SDK's calls return

    fn channels(&self) -> u32 {
        CHANNELS
    }

    fn apply(&mut self, cmd: &Command) -> Result<(), Self::Error> {
        // YOUR HARDWARE: write the torque to the drive and v_pa[..n] to the
        // amplifiers, clamped to their limits.
        self.torque = cmd.torque.clamp(-TORQUE_LIMIT, TORQUE_LIMIT);
        let n = cmd.channels.min(CHANNELS) as usize;
        self.v_pa = [0.0; MAX_CHANNELS];
        for (out, v) in self.v_pa.iter_mut().zip(&cmd.v_pa[..n]) {
            *out = v.clamp(-VOLTAGE_LIMIT, VOLTAGE_LIMIT);
        }
        Ok(())
    }

    fn safe_state(&mut self) -> Result<(), Self::Error> {
        // YOUR HARDWARE: zero torque, zero volts, amplifiers disabled, now.
        self.torque = 0.0;
        self.v_pa = [0.0; MAX_CHANNELS];
        Ok(())
    }

    fn read(&mut self, tick: &Tick, m: &mut Measurement) -> Result<(), Self::Error> {
        // YOUR HARDWARE: read the encoder, the rate, the load cell and the
        // sensor plates; leave `status` 0 (no SIMULATED bit) on real hardware.
        let dt = tick.period_ns as f64 * 1e-9;
        for _ in 0..tick.periods {
            let accel = (self.torque - 0.1 * self.theta_dot - 0.5 * self.force()) / 0.185;
            self.theta_dot += accel * dt;
            self.theta += self.theta_dot * dt;
        }
        m.theta = self.theta;
        m.theta_dot = self.theta_dot;
        m.force = self.force();
        // YOUR HARDWARE: if the drive and the amplifiers report what they
        // apply (drive current, monitor outputs), put it here and set
        // READBACK_VALID: `flexlink check-driver` can then verify the safe
        // state, and flexlinkd latches READBACK when it disagrees with the
        // command. Without it the checker says "outputs NOT verified".
        m.readback_torque = self.torque;
        m.readback_v_pa = self.v_pa;
        m.status = plant_status::SIMULATED | plant_status::READBACK_VALID;
        Ok(())
    }
}

fn main() -> ExitCode {
    flexlink_driver::logging::init("info");
    let (mut prefix, mut pacing, mut rate) = ("flexlink".to_string(), Pacing::Realtime, 10_000.0);
    let mut rt = RtSetup::default();
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = || args.next().unwrap_or_default();
        match arg.as_str() {
            "--prefix" => prefix = value(),
            "--lockstep" => pacing = Pacing::Lockstep,
            "--realtime" => pacing = Pacing::Realtime,
            "--rate" => rate = value().parse().unwrap_or(f64::NAN),
            "--priority" => match value().parse() {
                Ok(p) => (rt.priority, rt.lock_memory) = (p, p > 0),
                Err(_) => return fail(2, "--priority: expected 0..=99"),
            },
            "--cpu" => match value().parse() {
                Ok(c) => rt.cpu = Some(c),
                Err(_) => return fail(2, "--cpu: expected a CPU number"),
            },
            other => return fail(2, &format!("unknown argument {other:?}")),
        }
    }
    // The watchdog: 5 ms, below the protocol's 10 ms.
    let config = match DriverConfig::new(&prefix, pacing, rate, 0.005) {
        Ok(c) => c.with_rt(rt),
        Err(e) => return fail(2, &e.to_string()),
    };
    let mut driver = match Driver::open(config, "my-driver") {
        Ok(d) => d,
        Err(e) => return fail(1, &e.to_string()),
    };
    tracing::info!("driver on {prefix:?}, {pacing:?} at {rate} Hz");
    match driver.run(&mut Rig::default()) {
        Ok(summary) => tracing::info!("stopped, outputs safe: {summary:?}"),
        Err(e) => return fail(1, &e.to_string()),
    }
    ExitCode::SUCCESS
}

fn fail(code: u8, msg: &str) -> ExitCode {
    eprintln!("my-flexlink-driver: error: {msg}");
    ExitCode::from(code)
}
