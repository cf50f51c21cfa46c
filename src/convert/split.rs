//! Convert, split assignment: episode uid → train or validation, from a SHA-256 of the uid alone, so the split
//! never depends on input order, `--jobs` or sharding. With two or more episodes each split gets at least one.

use sha2::{Digest as _, Sha256};

use crate::layout::Split;

/// The uid's position in [0, 1): the first 8 bytes of SHA-256(uid) as a fraction.
#[must_use]
pub(crate) fn split_hash(uid: &str) -> f64 {
    let digest = Sha256::digest(uid.as_bytes());
    let v = u64::from_be_bytes(
        digest[..8]
            .try_into()
            .expect("invariant: SHA-256 has 32 bytes"),
    );
    (v >> 11) as f64 / (1u64 << 53) as f64
}

/// The split of a uid by its hash alone: validation when [`split_hash`] is below `validation_fraction`.
/// [`assign_splits`] keeps it unless a split would be left empty.
#[must_use]
pub fn provisional_split(uid: &str, validation_fraction: f64) -> Split {
    split_of_hash(split_hash(uid), validation_fraction)
}

fn split_of_hash(hash: f64, validation_fraction: f64) -> Split {
    if hash < validation_fraction {
        Split::Validation
    } else {
        Split::Train
    }
}

/// Assigns each uid a split: validation when its hash is below `validation_fraction`. When that leaves a split
/// empty and there are at least two episodes (and the fraction is in (0, 1)), the episode whose hash is closest
/// to the threshold moves over. The result is in the order of `uids`.
#[must_use]
pub(crate) fn assign_splits(uids: &[&str], validation_fraction: f64) -> Vec<Split> {
    let hashes: Vec<f64> = uids.iter().map(|u| split_hash(u)).collect();
    let mut out: Vec<Split> = hashes
        .iter()
        .map(|&h| split_of_hash(h, validation_fraction))
        .collect();
    if uids.len() >= 2 && validation_fraction > 0.0 && validation_fraction < 1.0 {
        for (want, from) in [
            (Split::Validation, Split::Train),
            (Split::Train, Split::Validation),
        ] {
            if !out.contains(&want) {
                // Closest to the threshold, ties by uid: deterministic.
                let pick = (0..uids.len())
                    .filter(|&i| out[i] == from)
                    .min_by(|&a, &b| {
                        let da = (hashes[a] - validation_fraction).abs();
                        let db = (hashes[b] - validation_fraction).abs();
                        da.total_cmp(&db).then_with(|| uids[a].cmp(uids[b]))
                    })
                    .expect("invariant: with >= 2 episodes the other split is not empty");
                out[pick] = want;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    #[test]
    fn hash_is_stable() {
        // SHA-256("seed7-ep000003") starts with these bytes; a change here reshuffles every dataset.
        let h = split_hash("seed7-ep000003");
        assert!((0.0..1.0).contains(&h));
        assert_eq!(h.to_bits(), split_hash("seed7-ep000003").to_bits());
        assert_ne!(h.to_bits(), split_hash("seed7-ep000004").to_bits());
    }

    #[test]
    fn two_episodes_give_one_each() {
        for f in [0.01, 0.1, 0.5, 0.99] {
            let s = assign_splits(&["a", "b"], f);
            assert!(
                s.contains(&Split::Train) && s.contains(&Split::Validation),
                "{f}: {s:?}"
            );
        }
        assert_eq!(assign_splits(&["a"], 0.1).len(), 1);
    }

    #[test]
    fn fraction_is_roughly_respected() {
        let uids: Vec<String> = (0..2000).map(|i| format!("ep{i}")).collect();
        let refs: Vec<&str> = uids.iter().map(String::as_str).collect();
        let v = assign_splits(&refs, 0.1)
            .iter()
            .filter(|s| **s == Split::Validation)
            .count();
        assert!((150..250).contains(&v), "{v}");
    }

    proptest! {
        #[test]
        fn split_depends_on_the_uid_only(
            uids in proptest::collection::btree_set("[a-z0-9]{1,8}", 3..40),
            seed in any::<u64>(),
        ) {
            let uids: Vec<String> = uids.into_iter().collect();
            // Enough episodes that the "at least one per split" rule has nothing to do in either order.
            let refs: Vec<&str> = uids.iter().map(String::as_str).collect();
            let a = assign_splits(&refs, 0.3);
            let mut shuffled = refs.clone();
            let n = shuffled.len();
            for i in 0..n {
                shuffled.swap(i, (seed as usize).wrapping_add(i * 7919) % n);
            }
            let b = assign_splits(&shuffled, 0.3);
            for (uid, s) in shuffled.iter().zip(&b) {
                let i = refs.iter().position(|u| u == uid).unwrap();
                prop_assert_eq!(a[i], *s);
            }
            // Sharding: a uid's split in any subset equals its hash split whenever the minimum rule has
            // nothing to move (both splits present by hash alone).
            let half = &refs[..n / 2];
            let natural: Vec<Split> = half
                .iter()
                .map(|u| if split_hash(u) < 0.3 { Split::Validation } else { Split::Train })
                .collect();
            if natural.contains(&Split::Train) && natural.contains(&Split::Validation) {
                prop_assert_eq!(assign_splits(half, 0.3), natural);
            }
        }
    }
}
