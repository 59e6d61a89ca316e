//! Who a model must not train on: the held-out people of each dataset folder.
//!
//! A forecast has to hold on people the model has never seen, so the split is by person (the
//! index's `subject`), never by recording: two recordings of one person are one person. A folder
//! whose `subject` column names fewer than [`MIN_PEOPLE`] distinct values has no usable
//! identities (zed-handover's subject is the role, giver or receiver; kinect2-card-reach has one
//! actor): there the last `fraction` of its recordings in index order are held out — one
//! contiguous block, the closest stand-in for another session with other people.

pub use anticipate_core::sequence::dataset_of;
use anticipate_core::sequence::NormSequence;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// Fewer distinct subjects than this: the folder's `subject` is not a person.
pub const MIN_PEOPLE: usize = 3;

/// FNV-1a: a stable hash (std's hasher may change between releases).
pub fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct HeldOut {
    /// `<folder>/<subject>`: every recording of these people.
    pub subjects: BTreeSet<String>,
    /// `<folder>/<recording>`: for folders without identities.
    pub recordings: BTreeSet<String>,
    /// Per folder, how its part was chosen (for the model card).
    pub rule: BTreeMap<String, String>,
}

impl HeldOut {
    /// Holds out `fraction` of each folder's people (at least one, never all), the first ones in
    /// FNV(seed/folder/subject) order; folders without identities by a block of recordings.
    /// Sequences must carry qualified `subject` and `recording` (`load_datasets` does).
    pub fn choose(seqs: &[NormSequence], seed: u64, fraction: f64) -> HeldOut {
        let (people, recordings) = people_and_recordings(seqs);
        let mut out = HeldOut::default();
        for (dataset, subjects) in people {
            let pick = |n: usize| ((n as f64 * fraction).ceil() as usize).clamp(1, n.saturating_sub(1).max(1));
            if subjects.len() >= MIN_PEOPLE {
                let mut order: Vec<&str> = subjects.into_iter().collect();
                order.sort_by_key(|s| fnv(&format!("{seed}/{s}")));
                let k = pick(order.len());
                out.subjects.extend(order[..k].iter().map(|s| s.to_string()));
                out.rule.insert(
                    dataset.to_string(),
                    format!("by person: {k} of {} subjects held out (FNV-1a(seed/subject) order)", order.len()),
                );
            } else {
                let recs = &recordings[dataset];
                let k = pick(recs.len());
                out.recordings.extend(recs[recs.len() - k..].iter().map(|r| r.to_string()));
                out.rule.insert(
                    dataset.to_string(),
                    format!(
                        "no identities ({} distinct subject values): the last {k} of {} recordings in index order",
                        subjects.len(),
                        recs.len()
                    ),
                );
            }
        }
        out
    }

    pub fn holds(&self, s: &NormSequence) -> bool {
        self.subjects.contains(&s.subject) || self.recordings.contains(&s.recording)
    }
}

/// Per dataset folder: its subjects, and its recordings in order of appearance.
type Folders<'a> = (BTreeMap<&'a str, BTreeSet<&'a str>>, BTreeMap<&'a str, Vec<&'a str>>);

fn people_and_recordings<'a>(seqs: impl IntoIterator<Item = &'a NormSequence>) -> Folders<'a> {
    let mut people: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    let mut recordings: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for s in seqs {
        people.entry(dataset_of(&s.recording)).or_default().insert(&s.subject);
        let r = recordings.entry(dataset_of(&s.recording)).or_default();
        if !r.contains(&s.recording.as_str()) {
            r.push(&s.recording);
        }
    }
    (people, recordings)
}

/// Two folds of held-out sequences, for fitting something on one part of the held-out people and
/// scoring it on the other (`eval mpe --cross-fit`): per dataset folder, its people alternately
/// in sorted order where `by_person` says its `subject` is a person; otherwise (zed-handover's
/// subject is a role, and giver and receiver move nothing alike) by the first and second half of
/// its recordings in order. Every recording of a person is in one fold.
pub fn two_folds(seqs: &[NormSequence], by_person: impl Fn(&NormSequence) -> bool) -> Vec<usize> {
    let (people, recordings) = people_and_recordings(seqs);
    seqs.iter()
        .map(|s| {
            let d = dataset_of(&s.recording);
            let p = &people[d];
            if by_person(s) && p.len() >= 2 {
                p.iter().position(|x| *x == s.subject).unwrap_or(0) % 2
            } else {
                let r = &recordings[d];
                usize::from(2 * r.iter().position(|x| *x == s.recording).unwrap_or(0) >= r.len())
            }
        })
        .collect()
}

/// `k` folds of training sequences, for out-of-fold forecasts (`train --calibration-folds`):
/// per dataset folder with people (at least `MIN_PEOPLE` and `k` subject values), groups of
/// people who share a recording (an interaction's two people) dealt round-robin in sorted
/// order, so a fold's network never saw the session it forecasts. A folder without identities
/// has no people to keep apart: its sequences are in no fold (`None`), every fold's network
/// trains on them, and they are not forecast out of fold.
pub fn k_folds(seqs: &[&NormSequence], k: usize) -> Vec<Option<usize>> {
    let k = k.max(1);
    let (people, _) = people_and_recordings(seqs.iter().copied());
    // Per folder: each person's group, the smallest name of the people linked to it by
    // recordings (a fixed point of "take the smallest partner's group").
    let mut group: BTreeMap<&str, &str> = BTreeMap::new();
    for p in people.values().flatten() {
        group.insert(p, p);
    }
    let mut by_recording: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for s in seqs {
        by_recording.entry(&s.recording).or_default().push(&s.subject);
    }
    loop {
        let mut changed = false;
        for members in by_recording.values() {
            let least = members.iter().map(|m| group[m]).min().unwrap_or_default();
            for m in members {
                if group[m] != least {
                    group.insert(m, least);
                    changed = true;
                }
            }
        }
        // A person's group is its group's group, until nothing moves.
        for p in people.values().flatten() {
            let g = group[group[p]];
            if g != group[p] {
                group.insert(p, g);
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    // Per folder with people: its groups in sorted order, each dealt to fold (index mod k).
    let order: BTreeMap<&str, Vec<&str>> = people
        .iter()
        .filter(|(_, p)| p.len() >= MIN_PEOPLE.max(k))
        .map(|(d, p)| {
            let groups: BTreeSet<&str> = p.iter().map(|m| group[m]).collect();
            (*d, groups.into_iter().collect())
        })
        .collect();
    seqs.iter()
        .map(|s| {
            let groups = order.get(dataset_of(&s.recording))?;
            Some(groups.iter().position(|g| *g == group[s.subject.as_str()]).unwrap_or(0) % k)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seq(dataset: &str, subject: &str, recording: &str) -> NormSequence {
        NormSequence {
            name: String::new(),
            subject: format!("{dataset}/{subject}"),
            recording: format!("{dataset}/{recording}"),
            action: String::new(),
            root_m: vec![],
            unit: vec![],
            bones: vec![],
            world_m: vec![],
            exclude_limbs: vec![],
            arm_standin: vec![],
        }
    }

    #[test]
    fn people_are_held_out_whole_and_role_only_folders_by_recording_block() {
        let mut seqs = Vec::new();
        for p in 0..10 {
            for r in 0..3 {
                seqs.push(seq("nite", &format!("p{p}"), &format!("r{p}_{r}")));
            }
        }
        for r in 0..20 {
            seqs.push(seq("zed", "giver", &format!("m{r}")));
            seqs.push(seq("zed", "receiver", &format!("m{r}")));
        }
        let h = HeldOut::choose(&seqs, 1, 0.2);
        assert_eq!(h.subjects.len(), 2, "{h:?}");
        // Every recording of a held-out person is held out, none of the others.
        for s in seqs.iter().filter(|s| s.recording.starts_with("nite/")) {
            assert_eq!(h.holds(s), h.subjects.contains(&s.subject));
        }
        assert_eq!(h.recordings, (16..20).map(|r| format!("zed/m{r}")).collect());
        assert!(h.rule["zed"].contains("no identities"), "{:?}", h.rule);
        // Stable for a seed, different for another.
        assert_eq!(HeldOut::choose(&seqs, 1, 0.2), h);
        let other = (2..40).map(|seed| HeldOut::choose(&seqs, seed, 0.2).subjects).find(|s| *s != h.subjects);
        assert!(other.is_some(), "the seed does not change the held-out people");
    }

    #[test]
    fn two_folds_keep_each_person_whole_and_split_each_dataset() {
        let mut seqs = Vec::new();
        for p in 0..3 {
            for r in 0..2 {
                seqs.push(seq("nite", &format!("p{p}"), &format!("r{p}_{r}")));
            }
        }
        for r in 0..4 {
            seqs.push(seq("zed", "giver", &format!("m{r}")));
            seqs.push(seq("zed", "receiver", &format!("m{r}")));
        }
        let f = two_folds(&seqs, |s| s.recording.starts_with("nite/"));
        assert_eq!(f, vec![0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1]);
    }

    /// Interactions of pairs (two people per recording, each pair in three recordings), people
    /// alone (a person per recording) and a role-only folder: each group of people who share a
    /// recording lands whole in one fold, the folds are balanced, and the role-only folder is in
    /// none.
    #[test]
    fn k_folds_keep_an_interactions_people_together() {
        let mut seqs = Vec::new();
        for pair in 0..6 {
            for r in 0..3 {
                for user in 1..=2 {
                    seqs.push(seq("nite", &format!("pair{pair}_user{user}"), &format!("p{pair}_{r}")));
                }
            }
        }
        for p in 0..5 {
            seqs.push(seq("msr", &format!("s{p}"), &format!("a{p}")));
        }
        for r in 0..9 {
            seqs.push(seq("zed", "giver", &format!("m{r}")));
            seqs.push(seq("zed", "receiver", &format!("m{r}")));
        }
        let refs: Vec<&NormSequence> = seqs.iter().collect();
        let folds = k_folds(&refs, 3);
        let fold_of = |subject: &str| -> Vec<Option<usize>> {
            let mut f: Vec<Option<usize>> =
                seqs.iter().zip(&folds).filter(|(s, _)| s.subject == subject).map(|(_, f)| *f).collect();
            f.dedup();
            f
        };
        for pair in 0..6 {
            let (a, b) = (fold_of(&format!("nite/pair{pair}_user1")), fold_of(&format!("nite/pair{pair}_user2")));
            assert_eq!(a.len(), 1, "pair {pair}'s first person is in folds {a:?}");
            assert_eq!(a, b, "pair {pair}'s two people are in different folds");
        }
        let count = |prefix: &str, f: usize| {
            seqs.iter().zip(&folds).filter(|(s, g)| s.subject.starts_with(prefix) && **g == Some(f)).count()
        };
        for f in 0..3 {
            assert_eq!(count("nite/", f), 12, "nite fold {f}: two pairs of six sequences");
            assert!((1..=2).contains(&count("msr/", f)), "msr fold {f}");
        }
        // Roles are not people: the role-only folder is in no fold.
        assert!(seqs.iter().zip(&folds).all(|(s, f)| s.subject.starts_with("zed/") == f.is_none()));
    }
}
