//! Every WGSL file parses and validates with naga, is registered, and its `Params` struct
//! has the size of the Rust struct that mirrors it.

use std::collections::BTreeSet;

use relmobnet::ops::SHADERS;

fn rust_params_size(family: &str) -> usize {
    use std::mem::size_of;
    match family {
        "elementwise" => size_of::<relmobnet::ops::elementwise::Params>(),
        "matmul" => size_of::<relmobnet::ops::matmul::Params>(),
        "reduce" => size_of::<relmobnet::ops::reduce::Params>(),
        "norm" => size_of::<relmobnet::ops::norm::Params>(),
        "layout" => size_of::<relmobnet::ops::layout::Params>(),
        "loss" => size_of::<relmobnet::ops::loss::Params>(),
        "adam" => size_of::<relmobnet::optim::Params>(),
        "fma_peak" => size_of::<relmobnet::ops::peak::Params>(),
        "conv_dense" => size_of::<relmobnet::ops::conv_dense::Params>(),
        "conv_depthwise" => size_of::<relmobnet::ops::conv_depthwise::Params>(),
        "batchnorm" => size_of::<relmobnet::ops::batchnorm::Params>(),
        "pool" => size_of::<relmobnet::ops::pool::Params>(),
        "squeeze_excite" => size_of::<relmobnet::ops::squeeze_excite::Params>(),
        "frame_input" => size_of::<relmobnet::ops::frame::Params>(),
        other => panic!("shader family {other} has no Params size registered in this test"),
    }
}

#[test]
fn every_shader_file_is_registered_and_validates() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let on_disk: BTreeSet<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".wgsl"))
        .map(|n| n.trim_end_matches(".wgsl").to_string())
        .collect();
    let registered: BTreeSet<String> = SHADERS.iter().map(|(n, _)| n.to_string()).collect();
    assert_eq!(on_disk, registered, "shaders/ and ops::SHADERS must list the same families");

    for (family, source) in SHADERS {
        let module = naga::front::wgsl::parse_str(source)
            .unwrap_or_else(|e| panic!("{family}.wgsl: {}", e.emit_to_string(source)));
        let mut validator =
            naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all());
        validator.validate(&module).unwrap_or_else(|e| panic!("{family}.wgsl: {}", e.emit_to_string(source)));
        let params = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some("Params"))
            .unwrap_or_else(|| panic!("{family}.wgsl has no struct Params"));
        let naga::TypeInner::Struct { span, .. } = params.1.inner else { panic!("{family}: Params is not a struct") };
        assert_eq!(
            span as usize,
            rust_params_size(family),
            "{family}: WGSL Params is {span} bytes, the Rust mirror differs"
        );
        assert_eq!(span % 16, 0, "{family}: Params must be padded to 16 bytes");
    }
}
