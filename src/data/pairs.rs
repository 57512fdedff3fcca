//! Image pairs as RPNet makes them: RPNet's published lists (`train_set.txt`,
//! `validation_set.txt`, `test_set.txt`: three header lines, then
//! `PATH1 X Y Z W P Q R PATH2 X Y Z W P Q R` with the RPNet authors' absolute prefix, matched
//! on the `<Scene>/seqN/frame…` tail), the same generation rule for scenes without lists, and
//! a plain `img1 img2` format for our own lists.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use crate::data::cambridge::Frame;
use crate::error::{Error, Result};
use crate::rng::Rng;

/// A pair of frames of one split (indices into that split's frames).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Pair {
    pub first: usize,
    pub second: usize,
}

/// RPNet's rule: within one sequence, in name order, each image is paired with up to 8
/// others 6 to 20 positions away.
pub const PARTNERS: usize = 8;
pub const MIN_GAP: usize = 6;
pub const MAX_GAP: usize = 20;

/// Generates pairs of `frames` by RPNet's rule from a seed (never across sequences).
pub fn generate(frames: &[Frame], seed: u64) -> Vec<Pair> {
    let mut rng = Rng::new(seed);
    let mut by_seq: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, f) in frames.iter().enumerate() {
        by_seq.entry(f.sequence.as_str()).or_default().push(i);
    }
    let mut pairs = Vec::new();
    for (_, mut idx) in by_seq {
        idx.sort_by(|&a, &b| frames[a].name.cmp(&frames[b].name));
        for (pos, &i) in idx.iter().enumerate() {
            let mut candidates: Vec<usize> = (MIN_GAP..=MAX_GAP)
                .flat_map(|g| [pos.checked_sub(g), Some(pos + g)])
                .flatten()
                .filter(|&p| p < idx.len())
                .collect();
            rng.shuffle(&mut candidates);
            for &p in candidates.iter().take(PARTNERS) {
                pairs.push(Pair { first: i, second: idx[p] });
            }
        }
    }
    pairs
}

/// Maps the tail `<scene>/<seq>/<frame>` (or `<seq>/<frame>`) of a path to a frame index.
fn index_by_name(frames: &[Frame]) -> HashMap<&str, usize> {
    frames.iter().enumerate().map(|(i, f)| (f.name.as_str(), i)).collect()
}

/// The `seqN/frame…` part of an RPNet path, found after the scene name.
fn frame_tail<'a>(path: &'a str, scene: &str) -> Option<&'a str> {
    let marker = format!("{scene}/");
    match path.rfind(&marker) {
        Some(i) => Some(&path[i + marker.len()..]),
        None => {
            // No scene component: take the last two components.
            let mut parts = path.rsplitn(3, '/');
            let file = parts.next()?;
            let seq = parts.next()?;
            Some(&path[path.len() - file.len() - seq.len() - 1..])
        }
    }
}

/// Reads an RPNet pair list against the frames of one split. Each pair must name two
/// different known images of one sequence.
pub fn read_rpnet(path: &Path, scene: &str, frames: &[Frame]) -> Result<Vec<Pair>> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    parse_rpnet(path, &text, scene, frames)
}

/// Parses the text of an RPNet pair list; `path` names it in errors.
pub fn parse_rpnet(path: &Path, text: &str, scene: &str, frames: &[Frame]) -> Result<Vec<Pair>> {
    let index = index_by_name(frames);
    let err = |line: usize, m: String| Error::Format { path: path.to_path_buf(), message: format!("line {line}: {m}") };
    let mut pairs = Vec::new();
    for (i, line) in text.lines().enumerate().skip(3) {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 16 {
            return Err(err(i + 1, format!("expected 16 fields (two paths with 7 numbers each), found {}", f.len())));
        }
        let mut idx = [0usize; 2];
        for (k, p) in [f[0], f[8]].into_iter().enumerate() {
            let tail = frame_tail(p, scene).ok_or_else(|| err(i + 1, format!("cannot find seqN/frame in {p:?}")))?;
            idx[k] =
                *index.get(tail).ok_or_else(|| err(i + 1, format!("image {tail} is not in the split's label file")))?;
        }
        pairs.push(check_pair(frames, idx[0], idx[1]).map_err(|m| err(i + 1, m))?);
    }
    Ok(pairs)
}

fn check_pair(frames: &[Frame], a: usize, b: usize) -> std::result::Result<Pair, String> {
    if a == b {
        return Err(format!("image {} is paired with itself", frames[a].name));
    }
    if frames[a].sequence != frames[b].sequence {
        return Err(format!("{} and {} are from different sequences", frames[a].name, frames[b].name));
    }
    Ok(Pair { first: a, second: b })
}

/// Reads our plain list: one `img1 img2` per line (names as in the label file), `#` comments.
pub fn read_plain(path: &Path, frames: &[Frame]) -> Result<Vec<Pair>> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    parse_plain(path, &text, frames)
}

/// Parses the text of our plain pair list; `path` names it in errors.
pub fn parse_plain(path: &Path, text: &str, frames: &[Frame]) -> Result<Vec<Pair>> {
    let index = index_by_name(frames);
    let mut pairs = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let err = |m: String| Error::Format { path: path.to_path_buf(), message: format!("line {}: {m}", i + 1) };
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 2 {
            return Err(err(format!("expected two image names, found {} fields", f.len())));
        }
        let a = *index.get(f[0]).ok_or_else(|| err(format!("unknown image {}", f[0])))?;
        let b = *index.get(f[1]).ok_or_else(|| err(format!("unknown image {}", f[1])))?;
        pairs.push(check_pair(frames, a, b).map_err(err)?);
    }
    Ok(pairs)
}

/// Writes our plain list.
pub fn write_plain(path: &Path, frames: &[Frame], pairs: &[Pair]) -> Result<()> {
    let mut s = String::from("# image pairs: first second (relative pose first -> second)\n");
    for p in pairs {
        s.push_str(&format!("{} {}\n", frames[p.first].name, frames[p.second].name));
    }
    crate::fs::write_atomically(path, s.as_bytes())
}
