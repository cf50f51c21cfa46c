use super::*;

const MS: u64 = 1_000_000;

type Frames = Vec<(u64, u64, Vec<Option<Vec<f32>>>)>;

/// Runs the resampler over `(t_ms, event)`; returns (episode, k, values) per frame and the episodes' tasks.
fn run(
    rules: Rules,
    events: &[(u64, Event<Vec<f32>>)],
) -> (Frames, Vec<Option<String>>, ResampleCounts) {
    let mut r = Resampler::new(rules);
    let mut frames = Vec::new();
    let mut ends = Vec::new();
    let mut out = |o: Out<Vec<f32>>| -> Result<(), ()> {
        match o {
            Out::Frame { k, values, .. } => frames.push((ends.len() as u64, k, values)),
            Out::End { task } => ends.push(task),
        }
        Ok(())
    };
    for (t, e) in events {
        r.push(t * MS, e.clone(), &mut out).unwrap();
    }
    r.finish(&mut out).unwrap();
    (frames, ends, r.counts)
}

fn rules(period_ms: u64, streams: &[(u64, bool)]) -> Rules {
    Rules {
        period_ns: period_ms * MS,
        gap_ns: None,
        seconds_ns: None,
        streams: streams
            .iter()
            .map(|&(tol, interpolate)| StreamRule {
                tolerance_ns: tol * MS,
                interpolate,
            })
            .collect(),
    }
}

fn d(s: usize, v: f32) -> Event<Vec<f32>> {
    Event::Data(s, vec![v])
}

fn vals(f: &Frames) -> Vec<(u64, u64, Vec<Option<f32>>)> {
    f.iter()
        .map(|(e, k, v)| (*e, *k, v.iter().map(|x| x.as_ref().map(|x| x[0])).collect()))
        .collect()
}

#[test]
fn latest_within_tolerance_and_lead_in() {
    // Grid every 100 ms from t = 0 (the first message); stream 1 starts at 30 ms, so frame 0 is lead-in.
    let events = [
        (0, d(0, 1.0)),
        (30, d(1, 10.0)),
        (100, d(0, 2.0)),
        (150, d(1, 11.0)),
        (290, d(0, 3.0)),
        (400, d(0, 4.0)),
        (400, d(1, 12.0)),
    ];
    let (f, ends, c) = run(rules(100, &[(50, false), (80, false)]), &events);
    assert_eq!(
        vals(&f),
        vec![
            // t = 100: 2.0 at 100; 10.0 at 30 is 70 ms old (≤ 80).
            (0, 1, vec![Some(2.0), Some(10.0)]),
            // t = 200: stream 0's latest is 2.0 at 100 (100 ms old > 50): none; stream 1: 11.0 at 150 (50 ≤ 80).
            (0, 2, vec![None, Some(11.0)]),
            // t = 300: 3.0 at 290; stream 1's 11.0 is 150 ms old.
            (0, 3, vec![Some(3.0), None]),
            (0, 4, vec![Some(4.0), Some(12.0)]),
        ]
    );
    assert_eq!(ends, vec![None]);
    assert_eq!(
        c,
        ResampleCounts {
            frames: 5,
            lead_in: 1
        }
    );
}

#[test]
fn a_later_message_is_never_used() {
    // At t = 100 only the message at 100 counts, not the one at 101.
    let events = [
        (0, d(0, 1.0)),
        (100, d(0, 2.0)),
        (101, d(0, 3.0)),
        (200, d(0, 4.0)),
    ];
    let (f, _, _) = run(rules(100, &[(1000, false)]), &events);
    assert_eq!(
        vals(&f),
        vec![
            (0, 0, vec![Some(1.0)]),
            (0, 1, vec![Some(2.0)]),
            (0, 2, vec![Some(4.0)])
        ]
    );
}

#[test]
fn interpolation_blends_the_neighbours_within_tolerance() {
    let events = [
        (0, d(0, 0.0)),
        (40, d(0, 4.0)),
        (140, d(0, 14.0)),
        // t = 200: 14.0 at 140 is 60 ms old (> 50): none, whatever comes after.
        (280, d(0, 28.0)),
        (300, d(0, 30.0)),
    ];
    let (f, _, _) = run(rules(100, &[(50, true)]), &events);
    assert_eq!(
        vals(&f),
        vec![
            (0, 0, vec![Some(0.0)]),
            // t = 100 between 40 (4.0) and 140 (14.0): 60 ms from the one before (> 50): not within.
            (0, 1, vec![None]),
            (0, 2, vec![None]),
            (0, 3, vec![Some(30.0)]),
        ]
    );
    let events = [
        (0, d(0, 0.0)),
        (80, d(0, 8.0)),
        (120, d(0, 20.0)),
        (200, d(0, 0.0)),
    ];
    let (f, _, _) = run(rules(100, &[(30, true)]), &events);
    // t = 100: 80 → 8.0 and 120 → 20.0, both 20 ms away: 8 + (20 - 8) · 0.5 = 14.
    assert_eq!(
        vals(&f),
        vec![
            (0, 0, vec![Some(0.0)]),
            (0, 1, vec![Some(14.0)]),
            (0, 2, vec![Some(0.0)])
        ]
    );
    // Without interpolation the same stream takes the latest: 8.0.
    let (f, _, _) = run(rules(100, &[(30, false)]), &events);
    assert_eq!(vals(&f)[1], (0, 1, vec![Some(8.0)]));
}

#[test]
fn gaps_cut_episodes_and_each_grid_starts_at_its_first_message() {
    let mut r = rules(100, &[(100, false)]);
    r.gap_ns = Some(500 * MS);
    let events = [
        (0, d(0, 0.0)),
        (100, d(0, 1.0)),
        (600, d(0, 6.0)), // 500 ms after the last: not a gap (longer than 500 is)
        (1101, d(0, 11.0)),
        (1201, d(0, 12.0)),
        (1250, Event::Task("stack".into())),
    ];
    let (f, ends, _) = run(r, &events);
    assert_eq!(
        vals(&f),
        vec![
            (0, 0, vec![Some(0.0)]),
            (0, 1, vec![Some(1.0)]),
            (0, 2, vec![Some(1.0)]),
            (0, 3, vec![None]),
            (0, 4, vec![None]),
            (0, 5, vec![None]),
            (0, 6, vec![Some(6.0)]),
            (1, 0, vec![Some(11.0)]),
            (1, 1, vec![Some(12.0)]),
        ]
    );
    assert_eq!(ends, vec![None, Some("stack".into())]);
}

#[test]
fn markers_and_fixed_lengths_cut_episodes() {
    let events = [
        (0, d(0, 0.0)),
        (100, d(0, 1.0)),
        (150, Event::Marker),
        (200, d(0, 2.0)),
        (250, d(0, 2.5)),
        (300, d(0, 3.0)),
    ];
    let (f, ends, _) = run(rules(100, &[(100, false)]), &events);
    // The second episode starts at the marker (150): grid 150, 250; stream 0 starts at 200, so 150 is lead-in.
    assert_eq!(
        vals(&f),
        vec![
            (0, 0, vec![Some(0.0)]),
            (0, 1, vec![Some(1.0)]),
            (1, 1, vec![Some(2.5)])
        ]
    );
    assert_eq!(ends.len(), 2);
    let mut r = rules(100, &[(100, false)]);
    r.seconds_ns = Some(200 * MS);
    let events: Vec<_> = (0..6).map(|i| (i * 100, d(0, i as f32))).collect();
    let (f, ends, _) = run(r, &events);
    assert_eq!(
        vals(&f),
        vec![
            (0, 0, vec![Some(0.0)]),
            (0, 1, vec![Some(1.0)]),
            (1, 0, vec![Some(2.0)]),
            (1, 1, vec![Some(3.0)]),
            (2, 0, vec![Some(4.0)]),
            (2, 1, vec![Some(5.0)]),
        ]
    );
    assert_eq!(ends.len(), 3);
}

#[test]
fn reorder_sorts_within_its_window_and_counts_late_events() {
    let mut r: Reorder<()> = Reorder::new(100);
    let mut got = Vec::new();
    let mut out = |t: u64, _e: Event<()>| -> Result<(), ()> {
        got.push(t);
        Ok(())
    };
    for t in [10, 5, 50, 120, 30, 300, 100, 400] {
        r.push(t, Event::Marker, &mut out).unwrap();
    }
    r.finish(&mut out).unwrap();
    // 30 arrives after 120 released 5 and 10 (120 - 100 ≥ 10): still in order; 100 arrives after 300
    // released 120: late.
    assert_eq!(got, vec![5, 10, 30, 50, 120, 300, 400]);
    assert_eq!(r.late, 1);
}

fn row(k: u64, v: f32) -> Row<()> {
    Row {
        k,
        t_ns: k * 100 * MS,
        images: Vec::new(),
        vectors: vec![vec![v, 2.0 * v]],
    }
}

fn compose(
    derived: Vec<Derived>,
    min_rows: u64,
    episodes: &[&[Row<()>]],
) -> (Vec<Vec<Vec<f32>>>, ComposeCounts) {
    let mut c = Composer::new(derived, min_rows);
    let mut out = Vec::new();
    for ep in episodes {
        for r in ep.iter().cloned() {
            c.push(r, &mut |r: Row<()>| -> Result<(), ()> {
                out.push(r.vectors);
                Ok(())
            })
            .unwrap();
        }
        c.end(&mut |r: Row<()>| -> Result<(), ()> {
            out.push(r.vectors);
            Ok(())
        })
        .unwrap();
    }
    (out, c.counts)
}

#[test]
fn derive_next_and_delta_drop_the_frame_without_a_next() {
    let ep = [row(0, 1.0), row(1, 3.0), row(2, 6.0)];
    let (rows, counts) = compose(vec![Derived::Next(0), Derived::Delta(0)], 0, &[&ep]);
    assert_eq!(
        rows,
        vec![
            vec![vec![1.0, 2.0], vec![3.0, 6.0], vec![2.0, 4.0]],
            vec![vec![3.0, 6.0], vec![6.0, 12.0], vec![3.0, 6.0]],
        ]
    );
    assert_eq!(counts.no_future, 1);
    // A dropped frame in the middle (grid 1 missing): frame 0 has no next either.
    let ep = [row(0, 1.0), row(2, 6.0), row(3, 7.0)];
    let (rows, counts) = compose(vec![Derived::Delta(0)], 0, &[&ep]);
    assert_eq!(rows, vec![vec![vec![6.0, 12.0], vec![1.0, 2.0]]]);
    assert_eq!(counts.no_future, 2);
}

#[test]
fn horizons_look_ahead_and_short_episodes_are_dropped() {
    let long: Vec<Row<()>> = (0..5).map(|k| row(k, k as f32)).collect();
    let short: Vec<Row<()>> = (0..3).map(|k| row(k, 10.0 + k as f32)).collect();
    let (rows, counts) = compose(vec![Derived::Ahead(0, 2)], 3, &[&long, &short]);
    // The long episode keeps 3 rows (0, 1, 2 with targets at 2, 3, 4); the short one keeps 1 < 3: dropped.
    assert_eq!(
        rows,
        vec![
            vec![vec![0.0, 0.0], vec![2.0, 4.0]],
            vec![vec![1.0, 2.0], vec![3.0, 6.0]],
            vec![vec![2.0, 4.0], vec![4.0, 8.0]],
        ]
    );
    assert_eq!(
        counts,
        ComposeCounts {
            no_future: 4,
            short_episodes: 1,
            short_rows: 1
        }
    );
}
