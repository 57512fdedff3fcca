//! The `relmobnet.pretraining.*` metadata a pretrained backbone carries (how it was made), and
//! the contract every backbone the project ships or `relmobnet pretrain` writes must meet.

use std::collections::HashMap;
use std::path::Path;

use crate::error::Result;

/// The metadata every backbone this project ships or `relmobnet pretrain` writes must carry:
/// where it came from, the command, the data (generated worlds, never world 0), the steps,
/// the time, the held-out results and the commit. The error names what is missing.
pub fn check_backbone_metadata(meta: &HashMap<String, String>) -> std::result::Result<(), String> {
    for key in ["source", "command", "data", "steps", "seconds", "heldout", "commit"] {
        let k = format!("relmobnet.pretraining.{key}");
        if meta.get(&k).is_none_or(|v| v.trim().is_empty()) {
            return Err(format!("{k} is missing"));
        }
    }
    let data = &meta["relmobnet.pretraining.data"];
    let listed = data
        .strip_prefix("worlds ")
        .map(|rest| {
            rest.split(|c: char| !(c.is_ascii_digit() || c == '-' || c == ',' || c == ' ')).next().unwrap_or("")
        })
        .ok_or_else(|| format!("the data does not begin by naming its worlds: {data}"))?;
    let names_world_0 = listed.split([',', '-', ' ']).any(|w| w.trim() == "0");
    if listed.trim().is_empty() || names_world_0 || !data.contains("never the built-in square, world 0") {
        return Err(format!("the data must be generated worlds, never world 0: {data}"));
    }
    Ok(())
}

/// The `relmobnet.pretraining.*` metadata of a file (empty for other weights).
pub fn pretraining_metadata(path: &Path) -> Result<HashMap<String, String>> {
    let meta = super::read_metadata(path)?;
    Ok(meta.into_iter().filter(|(k, _)| k.starts_with("relmobnet.pretraining.")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_metadata_contract_names_what_is_missing_or_wrong() {
        let full = |data: &str| -> HashMap<String, String> {
            ["source", "command", "steps", "seconds", "heldout", "commit"]
                .iter()
                .map(|k| (format!("relmobnet.pretraining.{k}"), "x".to_string()))
                .chain([("relmobnet.pretraining.data".to_string(), data.to_string())])
                .collect()
        };
        let good = "worlds 1-4: turning (never the built-in square, world 0)";
        assert_eq!(check_backbone_metadata(&full(good)), Ok(()));
        let mut no_commit = full(good);
        no_commit.remove("relmobnet.pretraining.commit");
        assert!(check_backbone_metadata(&no_commit).unwrap_err().contains("commit"));
        for bad in ["worlds 0-4: (never the built-in square, world 0)", "worlds 1-4: walks", "squares 1-4"] {
            assert!(check_backbone_metadata(&full(bad)).is_err(), "{bad}");
        }
    }
}
