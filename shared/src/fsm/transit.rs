//! TRANSIT (paper Fig. 8): hover at one point, move to the other, stay, move back, for ever.

use nalgebra::Vector3;

#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum TransitState {
    Idle = 0,
    Update = 1,
    Stay = 2,
    Transit = 3,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TransitFsm {
    state: TransitState,
    /// false: the set point is the hold point (moving towards the target next).
    token: bool,
    hold: Vector3<f64>,
    target: Vector3<f64>,
    stay_ns: u64,
    reached_distance_m: f64,
    reached_speed_mps: f64,
    stay_since: u64,
    legs: u32,
}

impl TransitFsm {
    pub fn new(target: Vector3<f64>, stay_ns: u64, reached_distance_m: f64, reached_speed_mps: f64) -> Self {
        Self {
            state: TransitState::Idle,
            token: true,
            hold: Vector3::zeros(),
            target,
            stay_ns,
            reached_distance_m,
            reached_speed_mps,
            stay_since: 0,
            legs: 0,
        }
    }

    pub fn state(&self) -> TransitState {
        self.state
    }

    /// Legs flown to completion (reached the other point).
    pub fn legs(&self) -> u32 {
        self.legs
    }

    /// On entering AUTO: the hold point is where the quad is.
    pub fn start(&mut self, hold: Vector3<f64>) {
        self.hold = hold;
        self.token = true;
        self.state = TransitState::Update;
        self.legs = 0;
    }

    pub fn stop(&mut self) {
        self.state = TransitState::Idle;
    }

    /// The point the quad stays at (token false: the hold point).
    fn stay_point(&self) -> Vector3<f64> {
        if self.token {
            self.target
        } else {
            self.hold
        }
    }

    fn end_point(&self) -> Vector3<f64> {
        if self.token {
            self.hold
        } else {
            self.target
        }
    }

    /// One cycle; returns the position set point.
    pub fn step(&mut self, now: u64, position: Vector3<f64>, speed: f64) -> Vector3<f64> {
        match self.state {
            TransitState::Idle => position,
            TransitState::Update => {
                self.token = !self.token;
                self.stay_since = now;
                self.state = TransitState::Stay;
                self.stay_point()
            }
            TransitState::Stay => {
                if now.saturating_sub(self.stay_since) >= self.stay_ns {
                    self.state = TransitState::Transit;
                    return self.end_point();
                }
                self.stay_point()
            }
            TransitState::Transit => {
                let end = self.end_point();
                if (end - position).norm() < self.reached_distance_m && speed < self.reached_speed_mps {
                    self.legs += 1;
                    self.state = TransitState::Update;
                }
                end
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    #[test]
    fn transitions_table() {
        let hold = Vector3::new(0.0, 0.0, 1.0);
        let target = Vector3::new(1.5, 0.0, 1.0);
        let mut f = TransitFsm::new(target, 5 * S, 0.05, 0.1);
        assert_eq!(f.step(0, hold, 0.0), hold, "idle holds where it is");
        f.start(hold);
        use TransitState::*;
        // (time s, position, speed) -> (state after, set point)
        type Row = (u64, Vector3<f64>, f64, TransitState, Vector3<f64>);
        let table: &[Row] = &[
            (0, hold, 0.0, Stay, hold),
            (4, hold, 0.0, Stay, hold),
            (5, hold, 0.0, Transit, target),
            (6, Vector3::new(1.0, 0.0, 1.0), 1.0, Transit, target),
            // close but too fast: not reached
            (7, Vector3::new(1.49, 0.0, 1.0), 0.5, Transit, target),
            (8, Vector3::new(1.49, 0.0, 1.0), 0.05, Update, target),
            (8, Vector3::new(1.49, 0.0, 1.0), 0.05, Stay, target),
            (13, target, 0.0, Transit, hold),
            (15, hold, 0.0, Update, hold),
        ];
        for (t, pos, speed, state, sp) in table {
            let got = f.step(t * S, *pos, *speed);
            assert_eq!((f.state(), got), (*state, *sp), "at {t} s");
        }
        assert_eq!(f.legs(), 2);
    }
}
