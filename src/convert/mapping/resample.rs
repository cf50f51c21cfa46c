//! Convert, mapping, resampling (pure): samples of several streams in any order → time order ([`Reorder`]) →
//! episodes (cut at gaps, at fixed lengths, at markers) and frames on the fps grid ([`Resampler`]) → rows with
//! derived features and horizon targets ([`Composer`]).
//!
//! The grid of an episode starts at its first message: frame `k` is at `start + k · period`. Each stream's
//! value at a grid time is its latest message at or before it, if at most the stream's tolerance older;
//! an interpolated stream takes the linear blend of that message and the first one after the grid time when
//! both are within the tolerance. Frames before every stream has given its first message in the episode are
//! its lead-in (not written, counted); a later frame without a value of some stream is dropped and counted
//! per stream. Memory: the samples of the last tolerance (+ the reorder window), never the recording.

use std::collections::{BTreeMap, VecDeque};

/// A value that can be interpolated (numeric vectors; images cannot: `None`).
pub(crate) trait Lerp: Clone {
    /// `self` blended towards `next` by `w` in `[0, 1]`.
    fn lerp(&self, next: &Self, w: f64) -> Option<Self>;
}

impl Lerp for Vec<f32> {
    fn lerp(&self, next: &Self, w: f64) -> Option<Self> {
        (self.len() == next.len()).then(|| {
            self.iter()
                .zip(next)
                .map(|(&a, &b)| (f64::from(a) + (f64::from(b) - f64::from(a)) * w) as f32)
                .collect()
        })
    }
}

/// What happens at a time.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Event<P> {
    /// A message of stream `.0`.
    Data(usize, P),
    /// A message on the marker topic: a new episode starts here.
    Marker,
    /// A message on the task topic: the task text from here on.
    Task(String),
}

/// Orders events by time within a window: an event is released once an event `window_ns` later has arrived
/// (ties keep their arrival order); an event older than one released already is late (dropped, counted).
#[derive(Debug)]
pub(crate) struct Reorder<P> {
    window_ns: u64,
    pending: BTreeMap<(u64, u64), Event<P>>,
    seq: u64,
    newest_ns: u64,
    released_ns: Option<u64>,
    pub late: u64,
}

impl<P> Reorder<P> {
    #[must_use]
    pub fn new(window_ns: u64) -> Reorder<P> {
        Reorder {
            window_ns,
            pending: BTreeMap::new(),
            seq: 0,
            newest_ns: 0,
            released_ns: None,
            late: 0,
        }
    }

    /// Adds an event; `out` gets the events that are due, in time order.
    pub fn push<E>(
        &mut self,
        t_ns: u64,
        e: Event<P>,
        out: &mut impl FnMut(u64, Event<P>) -> Result<(), E>,
    ) -> Result<(), E> {
        if self.released_ns.is_some_and(|r| t_ns < r) {
            self.late += 1;
            return Ok(());
        }
        self.pending.insert((t_ns, self.seq), e);
        self.seq += 1;
        self.newest_ns = self.newest_ns.max(t_ns);
        while let Some(entry) = self.pending.first_entry() {
            let t = entry.key().0;
            if t.saturating_add(self.window_ns) > self.newest_ns {
                break;
            }
            let e = entry.remove();
            self.released_ns = Some(t);
            out(t, e)?;
        }
        Ok(())
    }

    /// Releases every pending event.
    pub fn finish<E>(
        &mut self,
        out: &mut impl FnMut(u64, Event<P>) -> Result<(), E>,
    ) -> Result<(), E> {
        while let Some(((t, _), e)) = self.pending.pop_first() {
            self.released_ns = Some(t);
            out(t, e)?;
        }
        Ok(())
    }
}

/// How one stream is sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamRule {
    pub tolerance_ns: u64,
    pub interpolate: bool,
}

/// How time-ordered events become episodes and frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rules {
    pub period_ns: u64,
    /// Cut where no event arrives for longer than this.
    pub gap_ns: Option<u64>,
    /// Cut every this long from an episode's start.
    pub seconds_ns: Option<u64>,
    pub streams: Vec<StreamRule>,
}

/// What the resampler hands on.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Out<P> {
    /// A grid frame past the lead-in: every stream's value (`None`: none within its tolerance).
    Frame {
        k: u64,
        t_ns: u64,
        values: Vec<Option<P>>,
    },
    /// The open episode ended; its task is the text of the latest task message so far.
    End { task: Option<String> },
}

/// Frames decided per episode that came before every stream had started.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub(crate) struct ResampleCounts {
    pub frames: u64,
    pub lead_in: u64,
}

#[derive(Debug)]
struct Open<P> {
    start_ns: u64,
    last_ns: u64,
    next_k: u64,
    streams: Vec<VecDeque<(u64, P)>>,
    first_ns: Vec<Option<u64>>,
}

/// Time-ordered events → episodes → grid frames.
#[derive(Debug)]
pub(crate) struct Resampler<P> {
    rules: Rules,
    /// How far past a grid time the events must have come before the frame is decided.
    delay_ns: u64,
    open: Option<Open<P>>,
    task: Option<String>,
    pub counts: ResampleCounts,
}

impl<P: Lerp> Resampler<P> {
    #[must_use]
    pub fn new(rules: Rules) -> Resampler<P> {
        let delay_ns = rules
            .streams
            .iter()
            .filter(|s| s.interpolate)
            .map(|s| s.tolerance_ns)
            .max()
            .unwrap_or(0);
        Resampler {
            rules,
            delay_ns,
            open: None,
            task: None,
            counts: ResampleCounts::default(),
        }
    }

    /// One event at `t_ns` (not earlier than the one before).
    pub fn push<E>(
        &mut self,
        t_ns: u64,
        e: Event<P>,
        out: &mut impl FnMut(Out<P>) -> Result<(), E>,
    ) -> Result<(), E> {
        let cut = match (&self.open, &e) {
            (Some(_), Event::Marker) => true,
            (Some(o), _) => {
                self.rules
                    .gap_ns
                    .is_some_and(|g| t_ns.saturating_sub(o.last_ns) > g)
                    || self
                        .rules
                        .seconds_ns
                        .is_some_and(|s| t_ns.saturating_sub(o.start_ns) >= s)
            }
            (None, _) => false,
        };
        if cut {
            self.close(out)?;
        }
        if let Event::Task(text) = e {
            self.task = Some(text);
            return Ok(());
        }
        let n = self.rules.streams.len();
        let open = self.open.get_or_insert_with(|| Open {
            start_ns: t_ns,
            last_ns: t_ns,
            next_k: 0,
            streams: (0..n).map(|_| VecDeque::new()).collect(),
            first_ns: vec![None; n],
        });
        open.last_ns = t_ns;
        // Frames whose every event has arrived: strictly before `t_ns - delay`.
        Self::decide(
            &self.rules,
            open,
            &mut self.counts,
            |g| g.saturating_add(self.delay_ns) < t_ns,
            out,
        )?;
        if let Event::Data(s, p) = e {
            open.streams[s].push_back((t_ns, p));
            open.first_ns[s].get_or_insert(t_ns);
        }
        Ok(())
    }

    /// Ends the open episode (the end of the input).
    pub fn finish<E>(&mut self, out: &mut impl FnMut(Out<P>) -> Result<(), E>) -> Result<(), E> {
        self.close(out)
    }

    fn close<E>(&mut self, out: &mut impl FnMut(Out<P>) -> Result<(), E>) -> Result<(), E> {
        let Some(mut open) = self.open.take() else {
            return Ok(());
        };
        let last = open.last_ns;
        Self::decide(&self.rules, &mut open, &mut self.counts, |g| g <= last, out)?;
        out(Out::End {
            task: self.task.clone(),
        })
    }

    fn decide<E>(
        rules: &Rules,
        open: &mut Open<P>,
        counts: &mut ResampleCounts,
        ready: impl Fn(u64) -> bool,
        out: &mut impl FnMut(Out<P>) -> Result<(), E>,
    ) -> Result<(), E> {
        loop {
            let k = open.next_k;
            let g = open.start_ns + k * rules.period_ns;
            if g > open.last_ns || !ready(g) {
                return Ok(());
            }
            open.next_k += 1;
            counts.frames += 1;
            let started = open.first_ns.iter().all(|f| f.is_some_and(|f| f <= g));
            if started {
                let values = open
                    .streams
                    .iter()
                    .zip(&rules.streams)
                    .map(|(q, r)| value_at(q, g, *r))
                    .collect();
                out(Out::Frame { k, t_ns: g, values })?;
            } else {
                counts.lead_in += 1;
            }
            // Keep, per stream, the latest sample at or before the next grid time and everything after.
            let next = g + rules.period_ns;
            for q in &mut open.streams {
                while q.len() >= 2 && q[1].0 <= next {
                    q.pop_front();
                }
            }
        }
    }
}

/// The value of a stream at grid time `g` from its samples (time order).
fn value_at<P: Lerp>(q: &VecDeque<(u64, P)>, grid_ns: u64, rule: StreamRule) -> Option<P> {
    let after = q.partition_point(|(t, _)| *t <= grid_ns);
    let (t1, before) = after
        .checked_sub(1)
        .map(|i| &q[i])
        .filter(|(t, _)| grid_ns - t <= rule.tolerance_ns)?;
    if rule.interpolate
        && *t1 < grid_ns
        && let Some((t2, next)) = q.get(after)
        && t2 - grid_ns <= rule.tolerance_ns
    {
        let w = (grid_ns - t1) as f64 / (t2 - t1) as f64;
        if let Some(v) = before.lerp(next, w) {
            return Some(v);
        }
    }
    Some(before.clone())
}

/// How a composed feature is made from the frame's own features.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Derived {
    /// The vector feature `.0` at the next frame.
    Next(usize),
    /// The next frame's vector feature `.0` minus this frame's.
    Delta(usize),
    /// The vector feature `.0` `.1` frames ahead.
    Ahead(usize, u32),
}

impl Derived {
    fn frames_ahead(self) -> u64 {
        match self {
            Derived::Next(_) | Derived::Delta(_) => 1,
            Derived::Ahead(_, k) => u64::from(k),
        }
    }
}

/// A frame with its own features: images and vectors in the plan's order.
#[derive(Debug, Clone, PartialEq)]
pub struct Row<I> {
    /// Grid index in the episode.
    pub k: u64,
    pub t_ns: u64,
    pub images: Vec<I>,
    /// The frame's own vectors, then the derived ones (filled by the [`Composer`]).
    pub vectors: Vec<Vec<f32>>,
}

/// What the composer did with the rows of an episode.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub(crate) struct ComposeCounts {
    /// Rows dropped because a derived feature or a horizon needs a frame that is not there.
    pub no_future: u64,
    /// Episodes dropped for being shorter than the minimum, and their rows.
    pub short_episodes: u64,
    pub short_rows: u64,
}

/// Rows → rows with the derived vectors appended; rows whose future is missing are dropped; episodes with
/// fewer than `min_rows` rows are dropped. Holds `max(frames ahead)` rows, and the first `min_rows` of an
/// episode until it is long enough.
#[derive(Debug)]
pub(crate) struct Composer<I> {
    derived: Vec<Derived>,
    ahead: u64,
    min_rows: u64,
    window: VecDeque<Row<I>>,
    /// Rows of the open episode held until it has `min_rows`.
    held: Vec<Row<I>>,
    released: u64,
    pub counts: ComposeCounts,
}

impl<I> Composer<I> {
    #[must_use]
    pub fn new(derived: Vec<Derived>, min_rows: u64) -> Composer<I> {
        let ahead = derived.iter().map(|d| d.frames_ahead()).max().unwrap_or(0);
        Composer {
            derived,
            ahead,
            min_rows,
            window: VecDeque::new(),
            held: Vec::new(),
            released: 0,
            counts: ComposeCounts::default(),
        }
    }

    /// A row of the open episode (grid indices ascending).
    pub fn push<E>(
        &mut self,
        row: Row<I>,
        out: &mut impl FnMut(Row<I>) -> Result<(), E>,
    ) -> Result<(), E> {
        let k = row.k;
        self.window.push_back(row);
        while let Some(front) = self.window.front() {
            if front.k + self.ahead > k {
                break;
            }
            self.pop_front(out)?;
        }
        Ok(())
    }

    /// The open episode ended: the rows left lack their future. Returns whether the episode was kept (it
    /// has `min_rows` rows, and at least one).
    pub fn end<E>(&mut self, out: &mut impl FnMut(Row<I>) -> Result<(), E>) -> Result<bool, E> {
        while !self.window.is_empty() {
            self.pop_front(out)?;
        }
        let kept = self.released > 0;
        if !kept && !self.held.is_empty() {
            self.counts.short_episodes += 1;
            self.counts.short_rows += self.held.len() as u64;
        }
        self.held.clear();
        self.released = 0;
        Ok(kept)
    }

    fn pop_front<E>(&mut self, out: &mut impl FnMut(Row<I>) -> Result<(), E>) -> Result<(), E> {
        let mut row = self
            .window
            .pop_front()
            .expect("invariant: called on a non-empty window");
        let find = |k: u64| self.window.iter().find(|r| r.k == k);
        let mut extra = Vec::with_capacity(self.derived.len());
        for d in &self.derived {
            let (f, ahead) = match *d {
                Derived::Next(f) | Derived::Delta(f) => (f, 1),
                Derived::Ahead(f, k) => (f, u64::from(k)),
            };
            let Some(future) = find(row.k + ahead) else {
                self.counts.no_future += 1;
                return Ok(());
            };
            let v = &future.vectors[f];
            extra.push(match d {
                Derived::Delta(_) => v.iter().zip(&row.vectors[f]).map(|(a, b)| a - b).collect(),
                _ => v.clone(),
            });
        }
        row.vectors.extend(extra);
        if self.released > 0 {
            self.released += 1;
            return out(row);
        }
        self.held.push(row);
        if self.held.len() as u64 >= self.min_rows.max(1) {
            for r in std::mem::take(&mut self.held) {
                self.released += 1;
                out(r)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
