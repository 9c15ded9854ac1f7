//! The protocol's clip split is written out in every pipeline and script that draws mocap
//! motion (RON has no include). This test keeps them all equal to the split that
//! `pipelines/protocol/SPLITS.md` defines, and the three lists disjoint.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The names of the list that follows `key: [` at or after `from`, and where it ends.
fn list_after(text: &str, key: &str, from: usize) -> Option<(Vec<String>, usize)> {
    let start = from + text[from..].find(&format!("{key}: ["))? + key.len() + 3;
    let end = start + text[start..].find(']')?;
    let names = text[start..end]
        .split(',')
        .map(|n| n.trim().trim_matches('\\').trim_matches('"').trim_matches('\\').to_string())
        .filter(|n| !n.is_empty())
        .collect();
    Some((names, end))
}

type Split = [Vec<String>; 3];

/// Every `explicit_split` of a text, as (train, validation, test).
fn splits(text: &str) -> Vec<Split> {
    let mut out = Vec::new();
    let mut at = 0;
    while let Some(p) = text[at..].find("explicit_split") {
        let from = at + p;
        let (train, e1) = list_after(text, "train", from).expect("a train list");
        let (validation, e2) = list_after(text, "validation", e1).expect("a validation list");
        let (test, e3) = list_after(text, "test", e2).expect("a test list");
        out.push([train, validation, test]);
        at = e3;
    }
    out
}

#[test]
fn every_pipeline_and_script_uses_the_split_of_splits_md() {
    let doc = std::fs::read_to_string(root().join("pipelines/protocol/SPLITS.md")).unwrap();
    let defined = splits(&doc);
    assert_eq!(defined.len(), 1, "SPLITS.md defines one split in its RON block");
    let defined = &defined[0];
    // Disjoint, and never a reserved clip.
    let all: Vec<&String> = defined.iter().flatten().collect();
    let mut unique = all.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), all.len(), "a clip is in two splits: {defined:?}");
    for reserved in ["01_03", "Boxing_Toes"] {
        assert!(all.iter().all(|c| c.as_str() != reserved), "{reserved} is held out");
    }
    assert!(defined.iter().all(|l| !l.is_empty()), "{defined:?}");

    let mut files: Vec<PathBuf> = vec![
        root().join("pipelines/pretrain_stream.ron"),
        root().join("pipelines/protocol/motion.sh"),
    ];
    for dir in ["pipelines/protocol", "pipelines/pretrain_stream"] {
        for e in std::fs::read_dir(root().join(dir)).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "ron") {
                files.push(p);
            }
        }
    }
    let mut checked = 0;
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        for s in splits(&text) {
            assert_eq!(&s, defined, "{} differs from SPLITS.md", f.display());
            checked += 1;
        }
    }
    assert!(checked >= 14, "only {checked} splits found");
}

#[test]
fn the_split_reader_sees_a_changed_list() {
    let a = r#"explicit_split: (train: ["a", "b"], validation: ["c"], test: ["d"])"#;
    let b = r#"explicit_split: (train: [\"a\", \"b\"], validation: [\"c\"], test: [\"e\"])"#;
    assert_eq!(splits(a)[0][0], vec!["a".to_string(), "b".to_string()]);
    assert_ne!(splits(a), splits(b));
    assert_eq!(splits(a)[0][..2], splits(b)[0][..2]);
}
