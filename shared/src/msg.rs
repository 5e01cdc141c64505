//! Messages exchanged between `reach-plant` and `reach-controller` over iceoryx2 shared memory.
//!
//! Every type is `#[repr(C)]`, fixed size, plain old data (no pointers, no heap), and
//! `ZeroCopySend`, so a sample is written once into shared memory and read in place by the other
//! process. Sizes are checked at compile time below so that a change is deliberate.

use iceoryx2_bb_derive_macros::ZeroCopySend;
#[allow(unused_imports)]
pub use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend as ZeroCopySendTrait;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Version of the wire layout; a peer with another version is refused.
pub const PROTOCOL_VERSION: u32 = 1;

/// Bits of [`StateSample::flags`].
pub mod state_flags {
    /// The run asks the controller to adapt (scenario `adapt = true`).
    pub const ADAPT: u32 = 1 << 0;
    /// The last sample of the run: the plant stops after it.
    pub const LAST: u32 = 1 << 1;
    /// The previous torque missed its deadline: `tip_acc` does not belong to the controller's last
    /// answer and must not be used for adaptation.
    pub const PREV_MISSED: u32 = 1 << 2;
    /// The plant is in safe hold (controller silent); `tip_acc` is not from a controller torque.
    pub const SAFE_HOLD: u32 = 1 << 3;
    /// The plant's protective stop is on: a joint passed the speed limit or the tip strayed
    /// from its move's line (see `hold`); the plant brakes the arm and ignores the controller's
    /// torque until the arm has been at rest for a while. The controller takes it as "the arm
    /// was lost" (an adaptive network is reset).
    pub const PROTECTIVE_STOP: u32 = 1 << 4;
}

/// Bits of [`TorqueSample::flags`].
pub mod torque_flags {
    /// The state was rejected (NaN, Inf or absurd): the torque is the safe torque.
    pub const SAFE_TORQUE: u32 = 1 << 0;
    /// The controller's adaptive network was reset to the trained model.
    pub const RESET: u32 = 1 << 1;
    /// The controller adapts.
    pub const ADAPTING: u32 = 1 << 2;
    /// The controller is recovering from a protective stop: a joint-space move to the target's
    /// elbow-down configuration, not the control law (see `control::Controller::compute`).
    pub const RECOVERING: u32 = 1 << 3;
}

/// State k, plant → controller. Published at t_k; answered by [`TorqueSample`] k.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("reach::StateSample")]
pub struct StateSample {
    /// Sample index k (counts from 0 for each plant run).
    pub seq: u64,
    /// Identifies the plant run (random at start): a new value means a new plant.
    pub plant_id: u64,
    /// CLOCK_MONOTONIC when the plant published, ns.
    pub send_ns: u64,
    /// Plant time t_k = k / rate_hz, s.
    pub t: f64,
    /// Joint angles, rad, and velocities, rad/s.
    pub q: [f64; 3],
    pub qd: [f64; 3],
    /// Tip position, m, at t_k.
    pub tip: [f64; 3],
    /// Measured tip velocity, m/s, at t_k (sensor noise included, if any).
    pub tip_vel: [f64; 3],
    /// Measured tip acceleration, m/s², just after torque k−1 was applied at t_{k−1} (an
    /// accelerometer sampled at the torque update), sensor noise included. Zero for k = 0.
    pub tip_acc: [f64; 3],
    /// Measured tip velocity at t_{k−1}, m/s: the velocity that pairs with `tip_acc`.
    pub tip_vel_prev: [f64; 3],
    /// Target r_d of the move in force, m, and its damping C, Ns/m.
    pub target: [f64; 3],
    pub damping: f64,
    /// Index of the move in force.
    pub move_index: u32,
    /// [`state_flags`].
    pub flags: u32,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    pub _pad: u32,
}

/// Torque k, controller → plant.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("reach::TorqueSample")]
pub struct TorqueSample {
    /// Echo of [`StateSample::seq`].
    pub seq: u64,
    /// Echo of [`StateSample::plant_id`].
    pub plant_id: u64,
    /// Identifies the controller run.
    pub controller_id: u64,
    /// Joint torques, Nm, already clipped to ±80 Nm.
    pub tau: [f64; 3],
    /// CLOCK_MONOTONIC when the controller received the state and when it published, ns.
    pub recv_ns: u64,
    pub send_ns: u64,
    /// Time spent on inference for this sample, ns.
    pub infer_ns: u32,
    /// Time the EBP update after the previous sample took, ns (0 when not adapting).
    pub ebp_prev_ns: u32,
    /// [`torque_flags`].
    pub flags: u32,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
}

/// Heartbeat/status, published by each side about every 100 ms.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("reach::Status")]
pub struct Status {
    /// The sender's run id (plant_id or controller_id).
    pub id: u64,
    /// CLOCK_MONOTONIC, ns.
    pub time_ns: u64,
    /// Samples handled so far.
    pub samples: u64,
    /// Deadline misses (plant) or overruns (controller).
    pub misses: u64,
    /// Samples refused as invalid (controller).
    pub rejected: u64,
    /// 0 = plant, 1 = controller.
    pub role: u32,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
}

impl StateSample {
    pub const ZERO: StateSample = StateSample {
        seq: 0,
        plant_id: 0,
        send_ns: 0,
        t: 0.0,
        q: [0.0; 3],
        qd: [0.0; 3],
        tip: [0.0; 3],
        tip_vel: [0.0; 3],
        tip_acc: [0.0; 3],
        tip_vel_prev: [0.0; 3],
        target: [0.0; 3],
        damping: 0.0,
        move_index: 0,
        flags: 0,
        version: PROTOCOL_VERSION,
        _pad: 0,
    };

    pub fn adapt(&self) -> bool {
        self.flags & state_flags::ADAPT != 0
    }

    /// Largest plausible |q| (rad): about 16,000 turns; the angle's f64 resolution there is
    /// still 1.5e-11 rad.
    pub const Q_MAX: f64 = 1e5;

    /// True when every number in the sample is finite and physically plausible.
    pub fn validate(&self) -> Result<(), InvalidState> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&self.q)
            || !finite(&self.qd)
            || !finite(&self.tip)
            || !finite(&self.tip_vel)
            || !finite(&self.tip_acc)
            || !finite(&self.tip_vel_prev)
            || !finite(&self.target)
            || !self.damping.is_finite()
            || !self.t.is_finite()
        {
            return Err(InvalidState::NotFinite);
        }
        let big = |v: &[f64], lim: f64| v.iter().any(|x| x.abs() > lim);
        // Generous physical bounds: 100 rad/s, 10 m, 1000 m/s². Joint angles may wind up (a
        // joint without a stop can turn many times after a loss of control, and the law, the
        // physics and the network input are 2π-periodic, see `control::network_input`); only
        // |q| above Q_MAX (where an f64 angle loses its precision) is absurd.
        if big(&self.q, Self::Q_MAX)
            || big(&self.qd, 100.0)
            || big(&self.tip, 10.0)
            || big(&self.target, 10.0)
            || big(&self.tip_vel, 100.0)
            || big(&self.tip_vel_prev, 100.0)
            || big(&self.tip_acc, 1000.0)
            || !(1.0..=10_000.0).contains(&self.damping)
        {
            return Err(InvalidState::Absurd);
        }
        Ok(())
    }
}

/// Why a state sample is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InvalidState {
    NotFinite,
    Absurd,
}

impl TorqueSample {
    pub const ZERO: TorqueSample = TorqueSample {
        seq: 0,
        plant_id: 0,
        controller_id: 0,
        tau: [0.0; 3],
        recv_ns: 0,
        send_ns: 0,
        infer_ns: 0,
        ebp_prev_ns: 0,
        flags: 0,
        version: PROTOCOL_VERSION,
    };
}

const _: () = assert!(core::mem::size_of::<StateSample>() == 224);
const _: () = assert!(core::mem::size_of::<TorqueSample>() == 80);
const _: () = assert!(core::mem::size_of::<Status>() == 48);
