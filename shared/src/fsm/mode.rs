//! RC mode logic: MANUAL / AUTO and the mission event, debounced so a flickering switch cannot
//! toggle the mode.

use crate::msg::{Event, RcMode, RcSample};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModeChange {
    None,
    EnteredAuto,
    LeftAuto,
    /// The event selector moved while in AUTO: the mission restarts.
    EventChanged,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModeLogic {
    debounce_ns: u64,
    mode: RcMode,
    event: Event,
    /// A different (mode, event) seen on the switches, and since when.
    pending: Option<((RcMode, Event), u64)>,
    /// Switch changes abandoned before the debounce time (a flickering switch).
    flickers: u64,
}

impl ModeLogic {
    pub fn new(debounce_ns: u64) -> Self {
        Self { debounce_ns, mode: RcMode::Manual, event: Event::Hover, pending: None, flickers: 0 }
    }

    /// Switch changes that did not last the debounce time, since start.
    pub fn flickers(&self) -> u64 {
        self.flickers
    }

    pub fn mode(&self) -> RcMode {
        self.mode
    }

    pub fn event(&self) -> Event {
        self.event
    }

    pub fn is_auto(&self) -> bool {
        self.mode == RcMode::Auto
    }

    /// Feeds the newest accepted RC sample of this cycle, if any. A switch position must hold
    /// for the debounce time before it takes effect.
    pub fn update(&mut self, now: u64, rc: Option<&RcSample>) -> ModeChange {
        let Some(rc) = rc else {
            return ModeChange::None;
        };
        let (Some(mode), Some(event)) = (rc.mode(), rc.event()) else {
            return ModeChange::None;
        };
        let wanted = (mode, event);
        if wanted == (self.mode, self.event) {
            if self.pending.take().is_some() {
                self.flickers += 1;
            }
            return ModeChange::None;
        }
        let since = match self.pending {
            Some((p, since)) if p == wanted => since,
            _ => {
                self.pending = Some((wanted, now));
                now
            }
        };
        if now.saturating_sub(since) < self.debounce_ns {
            return ModeChange::None;
        }
        self.pending = None;
        let before = self.mode;
        self.mode = mode;
        let event_changed = event != self.event;
        self.event = event;
        match (before, mode) {
            (RcMode::Manual, RcMode::Auto) => ModeChange::EnteredAuto,
            (RcMode::Auto, RcMode::Manual) => ModeChange::LeftAuto,
            (RcMode::Auto, RcMode::Auto) if event_changed => ModeChange::EventChanged,
            _ => ModeChange::None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn rc(mode: RcMode, event: Event) -> RcSample {
        RcSample { mode: mode as u8, event: event as u8, ..RcSample::default() }
    }

    #[test]
    fn transitions_table() {
        use Event::*;
        use ModeChange as C;
        use RcMode::*;
        let mut m = ModeLogic::new(60 * MS);
        let table: &[(u64, Option<RcSample>, ModeChange, RcMode)] = &[
            (0, Some(rc(Manual, PickPlace)), C::None, Manual),
            (60, Some(rc(Manual, PickPlace)), C::None, Manual),
            (100, Some(rc(Auto, PickPlace)), C::None, Manual),
            (159, Some(rc(Auto, PickPlace)), C::None, Manual),
            (160, Some(rc(Auto, PickPlace)), C::EnteredAuto, Auto),
            (200, None, C::None, Auto),
            // flicker shorter than the debounce: ignored
            (300, Some(rc(Manual, PickPlace)), C::None, Auto),
            (320, Some(rc(Auto, PickPlace)), C::None, Auto),
            (340, Some(rc(Manual, PickPlace)), C::None, Auto),
            (360, Some(rc(Auto, PickPlace)), C::None, Auto),
            (400, Some(rc(Auto, Chase)), C::None, Auto),
            (460, Some(rc(Auto, Chase)), C::EventChanged, Auto),
            (500, Some(rc(Manual, Chase)), C::None, Auto),
            (560, Some(rc(Manual, Chase)), C::LeftAuto, Manual),
        ];
        for (t, sample, change, mode) in table {
            assert_eq!(m.update(t * MS, sample.as_ref()), *change, "at {t} ms");
            assert_eq!(m.mode(), *mode, "at {t} ms");
        }
        assert_eq!(m.event(), Chase);
        assert_eq!(m.flickers(), 2, "the two short flips back to AUTO");
    }

    #[test]
    fn undecodable_mode_is_ignored() {
        let mut m = ModeLogic::new(0);
        let bad = RcSample { mode: 7, ..RcSample::default() };
        assert_eq!(m.update(0, Some(&bad)), ModeChange::None);
        assert_eq!(m.mode(), RcMode::Manual);
    }
}
