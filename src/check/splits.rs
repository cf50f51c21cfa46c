//! Check, splits: a data file never mixes splits, train episodes come first (both only for our datasets:
//! LeRobot's tools keep neither), and no episode uid is in two episodes (or two splits).

use std::collections::BTreeMap;

use super::target::Target;
use super::{Problems, Rule, Scan, SeenEpisode};
use crate::layout::Split;

pub(super) fn check_splits(ds: &Target, scan: &Scan, p: &mut Problems) {
    if ds.is_ours() {
        check_alignment(ds, scan, p);
    }
    let mut by_uid: BTreeMap<&str, Vec<&SeenEpisode>> = BTreeMap::new();
    // An episode without a uid (LeRobot's own) cannot leak by it.
    for e in scan.episodes.iter().filter(|e| !e.uid.is_empty()) {
        by_uid.entry(e.uid.as_str()).or_default().push(e);
    }
    for (uid, eps) in by_uid {
        if eps.len() > 1 {
            let splits: Vec<&str> = eps
                .iter()
                .map(|e| e.split.map_or("?", Split::as_str))
                .collect();
            let indices: Vec<i64> = eps.iter().map(|e| e.index).collect();
            p.add(
                Rule::SplitLeak,
                &ds.data_files[eps[1].file],
                format!("episode uid {uid} is in episodes {indices:?} (splits {splits:?})"),
            );
        }
    }
}

fn check_alignment(ds: &Target, scan: &Scan, p: &mut Problems) {
    for (fi, (_, _, splits)) in scan.files.iter().enumerate() {
        let mut distinct = splits.clone();
        distinct.sort();
        distinct.dedup();
        if distinct.len() > 1 {
            p.add(
                Rule::SplitAlignment,
                &ds.data_files[fi],
                "the file holds episodes of both train and validation",
            );
        }
    }
    let mut seen_validation = None;
    for e in &scan.episodes {
        match e.split {
            Some(Split::Validation) => {
                seen_validation.get_or_insert(e.index);
            }
            Some(Split::Train) => {
                if let Some(v) = seen_validation {
                    p.add(
                        Rule::SplitAlignment,
                        &ds.data_files[e.file],
                        format!(
                            "train episode {} comes after validation episode {v}: train episodes must come first",
                            e.index
                        ),
                    );
                }
            }
            None => p.add(
                Rule::SplitAlignment,
                &ds.data_files[e.file],
                format!("episode {} has no split", e.index),
            ),
        }
    }
}

pub(super) fn split_counts(scan: &Scan) -> (BTreeMap<String, u64>, BTreeMap<String, u64>) {
    let mut frames = BTreeMap::new();
    let mut episodes = BTreeMap::new();
    for e in &scan.episodes {
        let name = e.split.map_or("?", Split::as_str).to_owned();
        *frames.entry(name.clone()).or_insert(0) += e.rows as u64;
        *episodes.entry(name).or_insert(0) += 1;
    }
    (frames, episodes)
}
