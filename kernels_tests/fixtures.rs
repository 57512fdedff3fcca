//! The PyTorch fixtures themselves: present, f32, and stamped with the torch (and, where
//! torchvision made them, torchvision) versions that made them (tools/make_*fixtures.py; the
//! style network's need no torchvision).

use crate::common::Fixture;

#[test]
fn every_fixture_records_the_pytorch_versions_that_made_it() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("kernels_tests/fixtures");
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        let Some(stem) = name.strip_suffix(".safetensors") else { continue };
        let f = Fixture::load(stem);
        let style = f.metadata.get("generator").is_some_and(|g| g == "tools/make_style_fixtures.py");
        let keys: &[&str] = if style { &["torch"] } else { &["torch", "torchvision"] };
        for &key in keys {
            let v = f.metadata.get(key).unwrap_or_else(|| panic!("{name} lacks the {key} version"));
            assert!(v.chars().next().is_some_and(|c| c.is_ascii_digit()), "{name}: {key} version {v:?}");
        }
        assert!(!f.keys().is_empty());
        count += 1;
    }
    assert!(count >= 18, "expected the committed fixtures, found {count}");
}
