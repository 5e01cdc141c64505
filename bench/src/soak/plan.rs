//! The soak's scenario: randomized pick-and-place cycles, long enough to outlast the run.
//!
//! Cycle c (seeded ChaCha8, reproducible):
//!
//! 1. free reach to a random pick position, payload 0 (this is also the release of the previous
//!    cycle's payload), ends when the tip is still;
//! 2. one or two waypoints carrying a random payload in [0, 2] kg, each ending once the tip is
//!    within 50 mm (`switch_within_m = 0.05`);
//! 3. the place move to a random place position with the payload, ends when the tip is still.
//!
//! Every move has its own random damping C in [450, 850] Ns/m. All targets lie in the SPEC §1
//! workspace with a margin, and so does the straight segment from each target to the next (the
//! tip moves nearly straight), so no move passes the z axis, the shoulder or full stretch.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reach_shared::arm::workspace;
use reach_shared::glam::DVec3;
use reach_shared::scenario::{Move, Scenario};

/// Margin kept from the workspace boundary by targets and by the segments between them, m.
pub const MARGIN: f64 = 0.02;
/// Consecutive targets are at least this far apart, m (each move really moves).
pub const MIN_STEP: f64 = 0.10;
/// Lower bound of one cycle's duration used to size the scenario, s: the run never exhausts it.
pub const MIN_CYCLE_S: f64 = 2.0;

/// What one move of the scenario is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Pick,
    Waypoint,
    Place,
}

/// One planned cycle: indices into the scenario's move list.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CyclePlan {
    pub index: usize,
    /// The free reach to the pick position.
    pub pick_move: usize,
    /// The place move (the last of the cycle).
    pub place_move: usize,
    pub payload_kg: f64,
    pub pick: [f64; 3],
    pub place: [f64; 3],
    pub waypoints: usize,
}

/// The generated scenario and its cycle structure.
pub struct Plan {
    pub scenario: Scenario,
    pub cycles: Vec<CyclePlan>,
    /// Move index → (cycle, role).
    pub roles: Vec<(usize, Role)>,
}

fn inside(p: DVec3, m: f64) -> bool {
    let r = p.length();
    p.is_finite()
        && p.x > workspace::X_MIN + m
        && r >= workspace::R_MIN + m
        && r <= workspace::R_MAX - m
        && (p.x * p.x + p.y * p.y).sqrt() >= workspace::AXIS_MIN + m
}

/// The segment a → b stays inside the workspace (with the margin) and is long enough.
fn segment_ok(a: DVec3, b: DVec3) -> bool {
    if (b - a).length() < MIN_STEP {
        return false;
    }
    (0..=32).all(|i| inside(a.lerp(b, i as f64 / 32.0), MARGIN))
}

struct Gen {
    rng: ChaCha8Rng,
}

impl Gen {
    fn uniform(&mut self) -> f64 {
        self.rng.random::<f64>()
    }

    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    fn point(&mut self) -> DVec3 {
        loop {
            let p = workspace::sample(|| self.rng.random::<f64>());
            if inside(p, MARGIN) {
                return p;
            }
        }
    }

    /// A random workspace point reachable from `from` by a clean straight segment.
    fn point_from(&mut self, from: DVec3) -> DVec3 {
        loop {
            let p = self.point();
            if segment_ok(from, p) {
                return p;
            }
        }
    }

    fn damping(&mut self) -> f64 {
        // Whole Ns/m: the TOML stays short and readable.
        self.range(450.0, 850.0).round().clamp(450.0, 850.0)
    }

    /// Waypoints from `pick` to `place`: above the path (lifted), 1 or 2 of them, each segment
    /// clean. Falls back to random points if lifting leaves the workspace.
    fn waypoints(&mut self, pick: DVec3, place: DVec3) -> Vec<DVec3> {
        let n = if self.uniform() < 0.5 { 1 } else { 2 };
        for _ in 0..200 {
            let lift = |g: &mut Gen, p: DVec3| p + DVec3::new(0.0, 0.0, g.range(0.08, 0.25));
            let wps = if n == 1 {
                vec![lift(self, pick.lerp(place, 0.5))]
            } else {
                vec![lift(self, pick), lift(self, place)]
            };
            let mut prev = pick;
            let mut ok = true;
            for w in wps.iter().chain(std::iter::once(&place)) {
                ok &= inside(*w, MARGIN) && segment_ok(prev, *w);
                prev = *w;
            }
            if ok {
                return wps;
            }
        }
        // Random waypoints: always possible (every point has clean segments to many others).
        loop {
            let mut prev = pick;
            let mut wps = Vec::new();
            for _ in 0..n {
                let w = self.point_from(prev);
                wps.push(w);
                prev = w;
            }
            if segment_ok(prev, place) {
                return wps;
            }
        }
    }
}

/// A scenario of pick-and-place cycles lasting at least `duration_s` at `rate_hz`.
pub fn generate(rate_hz: f64, duration_s: f64, seed: u64) -> Plan {
    let mut g = Gen {
        rng: ChaCha8Rng::seed_from_u64(seed),
    };
    let n_cycles = (duration_s / MIN_CYCLE_S).ceil() as usize + 5;
    let start = g.point();
    let mut prev = start;
    let mut moves = Vec::new();
    let mut cycles = Vec::with_capacity(n_cycles);
    let mut roles = Vec::new();
    for c in 0..n_cycles {
        let pick = g.point_from(prev);
        // The place position must be reachable from the pick one with waypoints; any clean
        // point will do (waypoints() makes the detour).
        let place = g.point_from(pick);
        let payload = (g.range(0.0, 2.0) * 1000.0).round() / 1000.0;
        let pick_move = moves.len();
        moves.push(Move {
            target: pick.to_array(),
            damping: g.damping(),
            payload_kg: 0.0,
            switch_within_m: 0.0,
            timeout_s: 8.0,
        });
        roles.push((c, Role::Pick));
        let wps = g.waypoints(pick, place);
        for w in &wps {
            moves.push(Move {
                target: w.to_array(),
                damping: g.damping(),
                payload_kg: payload,
                switch_within_m: 0.05,
                timeout_s: 6.0,
            });
            roles.push((c, Role::Waypoint));
        }
        let place_move = moves.len();
        moves.push(Move {
            target: place.to_array(),
            damping: g.damping(),
            payload_kg: payload,
            switch_within_m: 0.0,
            timeout_s: 8.0,
        });
        roles.push((c, Role::Place));
        cycles.push(CyclePlan {
            index: c,
            pick_move,
            place_move,
            payload_kg: payload,
            pick: pick.to_array(),
            place: place.to_array(),
            waypoints: wps.len(),
        });
        prev = place;
    }
    let scenario = Scenario {
        rate_hz,
        start: start.to_array(),
        adapt: true,
        moves,
    };
    Plan {
        scenario,
        cycles,
        roles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_is_valid_and_reproducible() {
        let a = generate(1000.0, 120.0, 7);
        a.scenario.validate().expect("valid scenario");
        let text = a.scenario.to_toml();
        let back = Scenario::parse(&text).expect("round trip");
        assert_eq!(back, a.scenario);
        assert_eq!(generate(1000.0, 120.0, 7).scenario, a.scenario);
        assert!(a.cycles.len() >= 60);
        let mut prev = DVec3::from_array(a.scenario.start);
        for m in &a.scenario.moves {
            let t = DVec3::from_array(m.target);
            assert!(segment_ok(prev, t), "{prev} -> {t}");
            assert!((450.0..=850.0).contains(&m.damping));
            assert!((0.0..=2.0).contains(&m.payload_kg));
            prev = t;
        }
        for c in &a.cycles {
            assert_eq!(a.roles[c.pick_move], (c.index, Role::Pick));
            assert_eq!(a.roles[c.place_move], (c.index, Role::Place));
            assert!((1..=2).contains(&c.waypoints));
            assert_eq!(c.place_move - c.pick_move, c.waypoints + 1);
        }
    }
}
