//! Convert, mapping, plan: a checked (general) [`Mapping`] → the streams to read (one per distinct source with
//! its time source, tolerance and interpolation) and the features in column order (images, then the vectors,
//! then the horizon targets), with the rules of the resampler.

use serde::{Deserialize, Serialize};

use super::resample::{Derived, Rules, StreamRule};
use super::{Derive, IMAGES_PREFIX, Mapping, Source, TimeSource};
use crate::convert::config::DEFAULT_FPS;

/// What a stream reads from its topic.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum StreamWhat {
    /// Camera frames, optionally resized to `[width, height]`.
    Image {
        topic: String,
        resize: Option<[u32; 2]>,
    },
    /// Numeric values of one source.
    Numeric(Source),
}

/// One stream: a topic read one way.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamSpec {
    pub what: StreamWhat,
    pub time: TimeSource,
    pub tolerance_ns: u64,
    pub interpolate: bool,
}

impl StreamSpec {
    #[must_use]
    pub fn topic(&self) -> &str {
        match &self.what {
            StreamWhat::Image { topic, .. } => topic,
            StreamWhat::Numeric(s) => &s.topic,
        }
    }
}

/// How a feature is made.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FeatureKind {
    /// The frames of stream `.0`.
    Image(usize),
    /// The values of these streams, concatenated.
    Vector(Vec<usize>),
    /// From the vector feature `.1` (an index into [`Plan::vectors`]).
    Derived(Derive, usize),
    /// `target.<of>.h{k}`: the vector feature `.0` `.1` frames ahead.
    Target(usize, u32),
}

/// One output column.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlannedFeature {
    pub name: String,
    pub kind: FeatureKind,
}

/// A mapping, resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub fps: u32,
    pub streams: Vec<StreamSpec>,
    /// Image features in column order.
    pub images: Vec<PlannedFeature>,
    /// Vector features in column order: the read ones first, then the derived ones and the targets (in that
    /// order, each by name).
    pub vectors: Vec<PlannedFeature>,
    /// How many of [`Plan::vectors`] are read (the rest are derived).
    pub read_vectors: usize,
    pub rules: Rules,
    /// Episodes shorter than this many rows are dropped.
    pub min_rows: u64,
    pub marker_topic: Option<String>,
    pub task_topic: Option<String>,
}

/// The column of a horizon target of `feature` `k` frames ahead.
#[must_use]
pub(crate) fn target_column(feature: &str, k: u32) -> String {
    format!("target.{feature}.h{k}")
}

impl Plan {
    /// The plan of a checked, general mapping.
    ///
    /// # Panics
    /// If the mapping was not checked ([`Mapping::check`]) or is the snake preset.
    #[must_use]
    pub fn new(m: &Mapping) -> Plan {
        assert!(!m.is_snake(), "invariant: the snake preset has no plan");
        let fps = m.fps.unwrap_or(DEFAULT_FPS);
        let period_ns = 1_000_000_000 / u64::from(fps);
        let ms = |v: f64| (v * 1e6).round() as u64;
        let default_tol = m.tolerance_ms.map_or(period_ns, ms);
        let time = m.time.unwrap_or_default();
        let mut streams: Vec<StreamSpec> = Vec::new();
        let mut stream = |s: StreamSpec| -> usize {
            if let Some(i) = streams.iter().position(|x| *x == s) {
                return i;
            }
            streams.push(s);
            streams.len() - 1
        };
        let mut images = Vec::new();
        let mut vectors = Vec::new();
        let mut derived = Vec::new();
        for (name, f) in &m.features {
            let spec = |what: StreamWhat| StreamSpec {
                what,
                time: f.time.unwrap_or(time),
                tolerance_ns: f.tolerance_ms.map_or(default_tol, ms),
                interpolate: f.interpolate,
            };
            if name.starts_with(IMAGES_PREFIX) {
                let s = spec(StreamWhat::Image {
                    topic: f.topic.clone().expect("invariant: checked"),
                    resize: f.resize,
                });
                images.push(PlannedFeature {
                    name: name.clone(),
                    kind: FeatureKind::Image(stream(s)),
                });
            } else if let (Some(d), Some(of)) = (f.derive, &f.of) {
                derived.push((name.clone(), d, of.clone()));
            } else {
                let sources = f.sources.clone().unwrap_or_else(|| {
                    vec![Source {
                        topic: f.topic.clone().expect("invariant: checked"),
                        field: f.field.clone(),
                        names: f.names.clone(),
                        child_frame: f.child_frame.clone(),
                    }]
                });
                let ids = sources
                    .into_iter()
                    .map(|s| stream(spec(StreamWhat::Numeric(s))))
                    .collect();
                vectors.push(PlannedFeature {
                    name: name.clone(),
                    kind: FeatureKind::Vector(ids),
                });
            }
        }
        let read_vectors = vectors.len();
        let index_of = |vectors: &[PlannedFeature], of: &str| {
            vectors
                .iter()
                .position(|v| v.name == of)
                .expect("invariant: checked to be a read vector feature")
        };
        for (name, d, of) in derived {
            let i = index_of(&vectors, &of);
            vectors.push(PlannedFeature {
                name,
                kind: FeatureKind::Derived(d, i),
            });
        }
        if let Some(h) = &m.horizons {
            let i = index_of(&vectors, &h.of);
            let mut frames = h.frames.clone();
            frames.sort_unstable();
            frames.dedup();
            for k in frames {
                vectors.push(PlannedFeature {
                    name: target_column(&h.of, k),
                    kind: FeatureKind::Target(i, k),
                });
            }
        }
        let seconds = |s: f64| (s * 1e9).round() as u64;
        let rules = Rules {
            period_ns,
            gap_ns: m.episodes.gap_s.map(seconds),
            seconds_ns: m.episodes.seconds.map(seconds),
            streams: streams
                .iter()
                .map(|s| StreamRule {
                    tolerance_ns: s.tolerance_ns,
                    interpolate: s.interpolate,
                })
                .collect(),
        };
        Plan {
            fps,
            streams,
            images,
            vectors,
            read_vectors,
            rules,
            min_rows: m
                .episodes
                .min_seconds
                .map_or(0, |s| (s * f64::from(fps)).ceil() as u64),
            marker_topic: m.episodes.marker_topic.clone(),
            task_topic: m.task_topic.clone(),
        }
    }

    /// What the composer appends to each row: the derived vectors and the targets.
    #[must_use]
    pub fn derived(&self) -> Vec<Derived> {
        self.vectors[self.read_vectors..]
            .iter()
            .map(|v| match v.kind {
                FeatureKind::Derived(Derive::Next, i) => Derived::Next(i),
                FeatureKind::Derived(Derive::Delta, i) => Derived::Delta(i),
                FeatureKind::Target(i, k) => Derived::Ahead(i, k),
                _ => unreachable!("invariant: only derived features follow the read ones"),
            })
            .collect()
    }

    #[cfg(test)]
    /// The features a stream feeds (for messages naming what a frame lacked).
    #[must_use]
    pub(crate) fn features_of_stream(&self, stream: usize) -> Vec<&str> {
        self.images
            .iter()
            .chain(&self.vectors)
            .filter(|f| match &f.kind {
                FeatureKind::Image(s) => *s == stream,
                FeatureKind::Vector(ss) => ss.contains(&stream),
                _ => false,
            })
            .map(|f| f.name.as_str())
            .collect()
    }
}
