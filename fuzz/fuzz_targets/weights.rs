//! The weights check (safetensors header, dtypes, shapes, names) against a model-like list of
//! expected tensors: any bytes give checked values or an error, never a panic.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use relmobnet::weights::{check_file, Checked, Expected, LoadScope};

fuzz_target!(|data: &[u8]| {
    let expected = vec![
        ("features.0.0.weight".to_string(), Expected::Floats(vec![4, 3, 3, 3])),
        ("features.0.1.running_mean".to_string(), Expected::Floats(vec![4])),
        ("features.0.1.num_batches_tracked".to_string(), Expected::Counter),
        ("regressor.weight".to_string(), Expected::Floats(vec![7, 2])),
    ];
    for scope in [LoadScope::Full, LoadScope::Backbone] {
        if let Ok((values, _)) = check_file(Path::new("fuzz/weights.safetensors"), data, &expected, scope) {
            assert_eq!(values.len(), expected.len());
            for ((name, want), value) in expected.iter().zip(&values) {
                match (want, value) {
                    (Expected::Floats(dims), Some(Checked::Floats(v))) => {
                        assert_eq!(v.len(), dims.iter().product::<usize>(), "{name}")
                    }
                    (Expected::Counter, Some(Checked::Counter(_))) => {}
                    (_, None) => assert!(scope == LoadScope::Backbone && !name.starts_with("features."), "{name}"),
                    _ => panic!("{name}: value of the wrong kind"),
                }
            }
        }
    }
});
