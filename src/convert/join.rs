//! Convert, stage 3: camera frames + state messages (file order) → aligned rows. Each frame takes, per state
//! stream, the latest value at or before the frame's log time within a tolerance (never a later one); frames
//! are put on a fixed-fps grid, given head-position targets k frames ahead, and cut into pieces (episodes).
//!
//! Every input frame ends in exactly one bucket of [`JoinCounts`]: emitted, resampled away (more than one frame
//! in a grid slot), no state within tolerance, no future for a horizon, or in the gap between pieces.
//!
//! Empty grid slots (the grid is faster than the camera, `--fps` above the recording's rate) are filled with
//! the previous frame (image and states) while it is at most the tolerance older than the slot: sample and
//! hold, so that `timestamp = frame_index / fps` stays the real time and horizon targets k slots ahead exist.
//! Each such repeated row is counted as `held` and then goes into a bucket like an input frame, so
//! `frames_in + held = emitted + resampled + no_state + no_future + in_gap`.
//! Rows whose largest-horizon target does not exist (the last `max(horizons)` frames of a recording, or a target
//! slot whose frame was dropped) are not written: every written row has every target.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::config::ConvertConfig;
use crate::layout::manifest::JoinCounts;

/// How frames are aligned (part of the converter's config).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct JoinConfig {
    /// Grid period: `1e9 / fps`.
    pub period_ns: u64,
    /// A state value older than this (relative to the frame) does not count.
    pub tolerance_ns: u64,
    /// Horizons in frames, ascending, deduplicated.
    pub horizons: Vec<u32>,
    /// Frames per piece (`--episode-seconds * fps`); `None`: the whole recording is one piece.
    pub piece_frames: Option<u64>,
    /// Grid slots dropped between consecutive pieces (at least the largest horizon).
    pub gap_frames: u64,
}

/// The join settings of a conversion at `fps`.
#[must_use]
pub(crate) fn join_config(cfg: &ConvertConfig, fps: u32) -> JoinConfig {
    let period_ns = 1_000_000_000 / u64::from(fps.max(1));
    let tolerance_ns = cfg.tolerance_ms.map_or(period_ns, |ms| (ms * 1e6) as u64);
    let max_h = u64::from(cfg.horizons.last().copied().unwrap_or(0));
    JoinConfig {
        period_ns,
        tolerance_ns,
        horizons: cfg.horizons.clone(),
        piece_frames: cfg
            .episode_seconds
            .map(|s| ((s * f64::from(fps)).round() as u64).max(1)),
        gap_frames: max_h,
    }
}

/// One output row.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct JoinedFrame<P> {
    /// Grid slot from the first frame of the recording.
    pub slot: u64,
    /// Log time of the camera frame.
    pub time_ns: u64,
    /// Piece (episode within the recording) and row within it.
    pub piece: u64,
    pub frame_in_piece: u64,
    /// One value per state stream, in stream order.
    pub states: Vec<Vec<f32>>,
    /// Head x, y at slot + each horizon (stream 0's first two values).
    pub targets: Vec<[f32; 2]>,
    pub image: P,
    /// One frame per further camera (a view), joined as a state stream is: its latest frame at or before
    /// `time_ns` within the tolerance.
    pub views: Vec<P>,
}

#[derive(Debug, Clone, PartialEq)]
struct AsOf<V> {
    cur: Option<(u64, V)>,
    prev: Option<(u64, V)>,
}

impl<V> Default for AsOf<V> {
    fn default() -> Self {
        AsOf {
            cur: None,
            prev: None,
        }
    }
}

impl<V> AsOf<V> {
    fn set(&mut self, t: u64, v: V) {
        match &self.cur {
            Some((ct, _)) if t < *ct => {
                // An out-of-order older value: keep it only as the fallback if it is newer than `prev`.
                if self.prev.as_ref().is_none_or(|(pt, _)| t >= *pt) {
                    self.prev = Some((t, v));
                }
            }
            _ => self.prev = self.cur.replace((t, v)),
        }
    }

    /// The latest value at or before `t`, within `tol`.
    fn at(&self, t: u64, tol: u64) -> Option<&V> {
        [&self.cur, &self.prev]
            .into_iter()
            .flatten()
            .find(|(st, _)| *st <= t)
            .filter(|(st, _)| t - st <= tol)
            .map(|(_, v)| v)
    }
}

#[derive(Debug, Clone, PartialEq)]
struct Aligned<P> {
    slot: u64,
    time_ns: u64,
    states: Vec<Vec<f32>>,
    image: P,
    views: Vec<P>,
}

/// Everything of a [`Joiner`] that decides its future rows, except the per-piece row counters: two joiners
/// with equal states that are fed the same messages from then on emit the same rows and counts. Used to prove
/// that a join started partway into a recording (after a warm-up) has caught up with the serial join.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct JoinState<P> {
    streams: Vec<AsOf<Vec<f32>>>,
    views: Vec<AsOf<P>>,
    pending: VecDeque<(u64, P)>,
    t0: Option<u64>,
    last_slot: Option<u64>,
    back_is_latest: bool,
    horizon: VecDeque<Aligned<P>>,
    ready: usize,
}

/// The streaming join of one recording.
pub(crate) struct Joiner<P> {
    cfg: JoinConfig,
    streams: Vec<AsOf<Vec<f32>>>,
    /// The further cameras' frames.
    views: Vec<AsOf<P>>,
    pending: VecDeque<(u64, P)>,
    t0: Option<u64>,
    last_slot: Option<u64>,
    /// Whether the newest entry of `horizon` is the latest input frame (none dropped for a missing state
    /// since): only then may it fill the empty slots before the next frame.
    back_is_latest: bool,
    horizon: VecDeque<Aligned<P>>,
    next_row: Vec<u64>,
    ready: VecDeque<JoinedFrame<P>>,
    /// Per state stream: dropped frames (`no_state`) at which that stream had no value in tolerance.
    missing: Vec<u64>,
    pub counts: JoinCounts,
}

impl<P: Clone> Joiner<P> {
    /// A join over `stream_count` state streams; stream 0 is the head pose (x, y, yaw).
    #[must_use]
    pub fn new(cfg: JoinConfig, stream_count: usize) -> Self {
        Joiner {
            cfg,
            streams: vec![AsOf::default(); stream_count],
            views: Vec::new(),
            pending: VecDeque::new(),
            t0: None,
            last_slot: None,
            back_is_latest: false,
            horizon: VecDeque::new(),
            next_row: Vec::new(),
            ready: VecDeque::new(),
            missing: vec![0; stream_count],
            counts: JoinCounts::default(),
        }
    }

    /// A join whose grid starts at `t0_ns` (the log time of the recording's first camera frame) instead of at
    /// the first frame it is given: the join of a part of a recording.
    #[must_use]
    pub(crate) fn with_origin(cfg: JoinConfig, stream_count: usize, t0_ns: u64) -> Self {
        let mut j = Self::new(cfg, stream_count);
        j.t0 = Some(t0_ns);
        j
    }

    /// The join with `view_count` further cameras (pushed with [`Joiner::push_view`]); a frame lacking one
    /// in tolerance is dropped as `no_state`, counted for stream `stream_count + view`.
    #[must_use]
    pub fn with_views(mut self, view_count: usize) -> Self {
        self.views = (0..view_count).map(|_| AsOf::default()).collect();
        self.missing.resize(self.streams.len() + view_count, 0);
        self
    }

    /// The log time of the grid's slot 0 (the first camera frame), once known.
    #[must_use]
    pub(crate) fn origin(&self) -> Option<u64> {
        self.t0
    }

    /// The state that decides the rows to come (see [`JoinState`]).
    #[must_use]
    pub fn state(&self) -> JoinState<P> {
        JoinState {
            streams: self.streams.clone(),
            views: self.views.clone(),
            pending: self.pending.clone(),
            t0: self.t0,
            last_slot: self.last_slot,
            back_is_latest: self.back_is_latest,
            horizon: self.horizon.clone(),
            ready: self.ready.len(),
        }
    }

    /// Forgets what was counted and emitted so far (counts, per-stream misses, per-piece row numbers): from
    /// here on the join counts and numbers rows as if it had started now, its state kept.
    pub(crate) fn restart_counting(&mut self) {
        self.counts = JoinCounts::default();
        self.missing.iter_mut().for_each(|m| *m = 0);
        self.next_row.clear();
        self.ready.clear();
    }

    /// Per state stream, then per view: how many of the `no_state` frames lacked a value of it (a frame may
    /// lack several).
    #[must_use]
    pub(crate) fn no_state_by_stream(&self) -> &[u64] {
        &self.missing
    }

    /// A state value at log time `t`.
    pub(crate) fn push_state(&mut self, stream: usize, t: u64, value: Vec<f32>) {
        self.advance(t);
        self.streams[stream].set(t, value);
    }

    /// A frame of further camera `view` at log time `t`.
    pub fn push_view(&mut self, view: usize, t: u64, image: P) {
        self.advance(t);
        self.views[view].set(t, image);
    }

    /// A camera frame at log time `t`.
    pub(crate) fn push_frame(&mut self, t: u64, image: P) {
        self.advance(t);
        // The first frame pushed is the first resolved (first in, first out): slot 0 is its time.
        self.t0.get_or_insert(t);
        self.counts.frames_in += 1;
        self.pending.push_back((t, image));
    }

    /// Resolves everything: the recording has ended.
    pub fn finish(&mut self) {
        self.advance(u64::MAX);
        while let Some(front) = self.horizon.pop_front() {
            self.finalize(front);
        }
    }

    /// Rows ready to be written, in slot order.
    pub fn drain(&mut self) -> impl Iterator<Item = JoinedFrame<P>> + '_ {
        self.ready.drain(..)
    }

    /// Frames strictly before `t` can no longer get a state value at or before them: resolve them.
    fn advance(&mut self, t: u64) {
        while self.pending.front().is_some_and(|(ft, _)| *ft < t) {
            let (ft, image) = self.pending.pop_front().expect("invariant: front exists");
            self.resolve(ft, image);
        }
    }

    fn resolve(&mut self, t: u64, image: P) {
        let period = self.cfg.period_ns.max(1);
        let t0 = *self.t0.get_or_insert(t);
        let slot = (t.saturating_sub(t0) + period / 2) / period;
        if self.last_slot.is_some_and(|last| slot <= last) {
            self.counts.resampled += 1;
            return;
        }
        let mut states = Vec::with_capacity(self.streams.len());
        let (state_missing, view_missing) = self.missing.split_at_mut(self.streams.len());
        for (s, missing) in self.streams.iter().zip(state_missing) {
            match s.at(t, self.cfg.tolerance_ns) {
                Some(v) => states.push(v.clone()),
                None => *missing += 1,
            }
        }
        let mut views = Vec::with_capacity(self.views.len());
        for (v, missing) in self.views.iter().zip(view_missing) {
            match v.at(t, self.cfg.tolerance_ns) {
                Some(v) => views.push(v.clone()),
                None => *missing += 1,
            }
        }
        if states.len() < self.streams.len() || views.len() < self.views.len() {
            self.counts.no_state += 1;
            self.back_is_latest = false;
            return;
        }
        self.hold_until(slot, t0, period);
        self.last_slot = Some(slot);
        self.back_is_latest = true;
        self.horizon.push_back(Aligned {
            slot,
            time_ns: t,
            states,
            image,
            views,
        });
        let max_h = u64::from(self.cfg.horizons.last().copied().unwrap_or(0));
        // The newest entry stays until the next frame: it may have to fill the slots before that one.
        while self.horizon.len() > 1 && self.horizon.front().is_some_and(|f| f.slot + max_h <= slot)
        {
            let front = self.horizon.pop_front().expect("invariant: front exists");
            self.finalize(front);
        }
    }

    /// Fills the empty slots between the newest frame and `slot` with copies of it while it is within the
    /// tolerance of the slot's time.
    fn hold_until(&mut self, slot: u64, t0: u64, period: u64) {
        if !self.back_is_latest {
            return;
        }
        let Some(back) = self.horizon.back() else {
            return;
        };
        let mut fill = Vec::new();
        for k in back.slot + 1..slot {
            let slot_time = t0 + k * period;
            if slot_time.saturating_sub(back.time_ns) > self.cfg.tolerance_ns {
                break;
            }
            fill.push(Aligned {
                slot: k,
                time_ns: back.time_ns,
                states: back.states.clone(),
                image: back.image.clone(),
                views: back.views.clone(),
            });
        }
        self.counts.held += fill.len() as u64;
        self.horizon.extend(fill);
    }

    fn finalize(&mut self, f: Aligned<P>) {
        let mut targets = Vec::with_capacity(self.cfg.horizons.len());
        for &h in &self.cfg.horizons {
            let want = f.slot + u64::from(h);
            let found = if h == 0 {
                Some(&f.states)
            } else {
                self.horizon
                    .binary_search_by_key(&want, |a| a.slot)
                    .ok()
                    .map(|i| &self.horizon[i].states)
            };
            let Some(states) = found else {
                self.counts.no_future += 1;
                return;
            };
            targets.push([states[0][0], states[0][1]]);
        }
        let (piece, in_piece) = match self.cfg.piece_frames {
            Some(len) if len > 0 => {
                let cycle = len + self.cfg.gap_frames;
                (f.slot / cycle, f.slot % cycle)
            }
            _ => (0, 0),
        };
        if self.cfg.piece_frames.is_some_and(|len| in_piece >= len) {
            self.counts.in_gap += 1;
            return;
        }
        let piece_idx = piece as usize;
        if self.next_row.len() <= piece_idx {
            self.next_row.resize(piece_idx + 1, 0);
        }
        let frame_in_piece = self.next_row[piece_idx];
        self.next_row[piece_idx] += 1;
        self.counts.emitted += 1;
        self.ready.push_back(JoinedFrame {
            slot: f.slot,
            time_ns: f.time_ns,
            piece,
            frame_in_piece,
            states: f.states,
            targets,
            image: f.image,
            views: f.views,
        });
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn cfg(horizons: Vec<u32>, piece: Option<u64>, gap: u64) -> JoinConfig {
        JoinConfig {
            period_ns: 50,
            tolerance_ns: 50,
            horizons,
            piece_frames: piece,
            gap_frames: gap,
        }
    }

    fn run(c: JoinConfig, events: &[(bool, u64)]) -> (Vec<JoinedFrame<u64>>, JoinCounts) {
        let mut j = Joiner::new(c, 1);
        let mut out = Vec::new();
        for &(is_frame, t) in events {
            if is_frame {
                j.push_frame(t, t);
            } else {
                j.push_state(0, t, vec![t as f32, 0.0, 0.0]);
            }
            out.extend(j.drain());
        }
        j.finish();
        out.extend(j.drain());
        (out, j.counts)
    }

    #[test]
    fn a_pose_at_the_same_time_written_after_the_frame_is_used() {
        // Our writer logs the camera first, then the pose with the same log time.
        let (rows, counts) = run(
            cfg(vec![], None, 0),
            &[(true, 0), (false, 0), (true, 50), (false, 50)],
        );
        assert_eq!(
            rows.iter().map(|r| r.states[0][0]).collect::<Vec<_>>(),
            vec![0.0, 50.0]
        );
        assert_eq!(counts.emitted, 2);
    }

    #[test]
    fn horizons_take_the_head_position_k_frames_ahead_and_drop_rows_without_a_future() {
        let events: Vec<_> = (0..10)
            .flat_map(|i| [(false, i * 50), (true, i * 50)])
            .collect();
        let (rows, counts) = run(cfg(vec![1, 3], None, 0), &events);
        assert_eq!(rows.len(), 7);
        assert_eq!(rows[2].targets, vec![[150.0, 0.0], [250.0, 0.0]]);
        assert_eq!(counts.no_future, 3);
    }

    #[test]
    fn pieces_leave_a_gap() {
        let events: Vec<_> = (0..12)
            .flat_map(|i| [(false, i * 50), (true, i * 50)])
            .collect();
        let (rows, counts) = run(cfg(vec![2], Some(3), 2), &events);
        let pieces: Vec<_> = rows
            .iter()
            .map(|r| (r.piece, r.frame_in_piece, r.slot))
            .collect();
        assert_eq!(
            pieces,
            vec![
                (0, 0, 0),
                (0, 1, 1),
                (0, 2, 2),
                (1, 0, 5),
                (1, 1, 6),
                (1, 2, 7)
            ]
        );
        assert_eq!((counts.in_gap, counts.no_future), (4, 2));
    }

    #[test]
    fn upsampling_holds_frames_so_horizons_have_a_future() {
        // A 20 fps camera (every 50) on a 40 fps grid (period 25, tolerance one grid period).
        let c = JoinConfig {
            period_ns: 25,
            tolerance_ns: 25,
            horizons: vec![3],
            piece_frames: None,
            gap_frames: 0,
        };
        let events: Vec<_> = (0..10)
            .flat_map(|i| [(false, i * 50), (true, i * 50)])
            .collect();
        let (rows, counts) = run(c, &events);
        // 10 frames + 9 held copies = 19 slots; the last 3 have no slot 3 ahead.
        assert_eq!(counts.held, 9);
        assert_eq!((counts.emitted, counts.no_future), (16, 3));
        assert_eq!(
            rows.iter().map(|r| r.slot).collect::<Vec<_>>(),
            (0..16).collect::<Vec<_>>()
        );
        // Row 1 (slot 1, 25) repeats the frame at 0; its target (slot 4, 100) is the pose at 100.
        assert_eq!((rows[1].time_ns, rows[1].states[0][0]), (0, 0.0));
        assert_eq!(rows[1].targets, vec![[100.0, 0.0]]);
        assert_eq!(rows[2].targets, vec![[100.0, 0.0]]);
    }

    #[test]
    fn a_gap_longer_than_the_tolerance_is_not_filled() {
        let (rows, counts) = run(
            cfg(vec![], None, 0),
            &[(false, 0), (true, 0), (false, 200), (true, 200)],
        );
        assert_eq!(counts.held, 1);
        assert_eq!(
            rows.iter().map(|r| (r.slot, r.time_ns)).collect::<Vec<_>>(),
            vec![(0, 0), (1, 0), (4, 200)]
        );
    }

    #[test]
    fn dropped_frames_are_counted_per_stream_that_lacked_a_value() {
        let mut j = Joiner::new(cfg(vec![], None, 0), 2);
        j.push_state(0, 0, vec![0.0; 3]);
        j.push_frame(0, 0u64); // stream 1 has nothing yet
        j.push_state(1, 60, vec![1.0]);
        j.push_frame(100, 100); // stream 0 is 100 old (tolerance 50), stream 1 is 40 old
        j.push_state(0, 150, vec![0.0; 3]);
        j.push_state(1, 150, vec![2.0]);
        j.push_frame(150, 150); // both fresh
        j.push_frame(300, 300); // both stale
        j.finish();
        assert_eq!(j.drain().map(|r| r.time_ns).collect::<Vec<_>>(), vec![150]);
        assert_eq!(j.counts.no_state, 3);
        assert_eq!(j.no_state_by_stream(), &[2, 2]);
    }

    #[test]
    fn views_are_joined_as_states_and_a_frame_without_one_is_dropped() {
        let mut j = Joiner::new(cfg(vec![], None, 0), 1).with_views(1);
        let mut rows = Vec::new();
        // Our writer logs every camera of a step at one log time, the gridded one first.
        for t in [0u64, 50, 100] {
            j.push_state(0, t, vec![0.0; 3]);
            j.push_frame(t, t);
            if t != 50 {
                j.push_view(0, t, t + 1000);
            }
            rows.extend(j.drain());
        }
        j.finish();
        rows.extend(j.drain());
        // At 50 the view's latest frame is the one at 0: 50 old, within the tolerance.
        assert_eq!(
            rows.iter()
                .map(|r| (r.image, r.views.clone()))
                .collect::<Vec<_>>(),
            vec![(0, vec![1000]), (50, vec![1000]), (100, vec![1100])]
        );
        let mut j = Joiner::new(cfg(vec![], None, 0), 1).with_views(1);
        j.push_state(0, 0, vec![0.0; 3]);
        j.push_frame(0, 0u64);
        j.finish();
        assert_eq!(j.drain().count(), 0);
        assert_eq!(j.counts.no_state, 1);
        assert_eq!(j.no_state_by_stream(), &[0, 1]);
    }

    #[test]
    fn stale_states_are_not_used() {
        let (rows, counts) = run(cfg(vec![], None, 0), &[(false, 0), (true, 50), (true, 200)]);
        assert_eq!(rows.len(), 1);
        assert_eq!(counts.no_state, 1);
    }

    proptest! {
        #[test]
        fn never_a_future_state_and_every_frame_accounted_for(
            raw in proptest::collection::vec((any::<bool>(), 0u64..2000), 0..200),
            horizons in proptest::collection::btree_set(0u32..6, 0..3),
            piece in proptest::option::of(1u64..8),
        ) {
            let horizons: Vec<u32> = horizons.into_iter().collect();
            let gap = u64::from(horizons.last().copied().unwrap_or(0));
            let (rows, c) = run(cfg(horizons, piece, gap), &raw);
            let frames = raw.iter().filter(|e| e.0).count() as u64;
            prop_assert_eq!(c.frames_in, frames);
            prop_assert_eq!(c.emitted + c.resampled + c.no_state + c.no_future + c.in_gap, frames + c.held);
            prop_assert_eq!(rows.len() as u64, c.emitted);
            for r in &rows {
                // The state value is the state's log time: never after the frame, never older than the tolerance.
                let st = r.states[0][0] as u64;
                prop_assert!(st <= r.time_ns && r.time_ns - st <= 50, "{} {}", st, r.time_ns);
            }
            let mut slots: Vec<_> = rows.iter().map(|r| r.slot).collect();
            let n = slots.len();
            slots.dedup();
            prop_assert_eq!(slots.len(), n, "a slot was emitted twice");
        }
    }
}
