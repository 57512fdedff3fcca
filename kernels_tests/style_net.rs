//! fast-neural-style's transformer network on the engine against PyTorch (fixtures from
//! tools/make_style_fixtures.py, weights rebuilt from the fixtures' splitmix64 formula): both
//! layouts' state_dict names and shapes, the network's output, loading a safetensors file
//! (layout, channel order, errors) and the RGB8 wrapper (channel order, crop, rounding).
//! Tolerance of the network: 16 convolutions in f32 with sums of up to 2 592 products, each
//! renormalised by an instance norm, so the error stays at f32 summation level: measured max
//! abs 9.5e-6 on outputs up to 2.6 (rel ~4e-6); limits rel L2 1e-4 (the bound) and max
//! abs 1e-4 (10× the measured error).

use std::collections::HashMap;

use relmobnet::nn::{ChannelOrder, Module, Slot, TransformerNet, Upsampling};

use crate::common::*;

const LAYOUTS: [(&str, Upsampling); 2] = [("transposed", Upsampling::Transposed), ("nearest", Upsampling::NearestConv)];

/// `fixture_value` of tools/make_style_fixtures.py.
fn fixture_value(index: usize, name: &str, shape: &[usize]) -> Vec<f32> {
    let n: usize = shape.iter().product();
    (0..n as u64)
        .map(|i| {
            let u = fixture_uniform(index, i);
            let v = if shape.len() == 4 {
                u * (3.0 / (shape[1] * shape[2] * shape[3]) as f64).sqrt()
            } else if name.ends_with("weight") {
                1.0 + 0.2 * u
            } else {
                0.1 * u
            };
            v as f32
        })
        .collect()
}

fn fixture_net(layout: Upsampling, order: ChannelOrder) -> TransformerNet {
    let mut net = TransformerNet::new(gpu(), layout, order).unwrap();
    let mut index = 0;
    net.visit("", &mut |name, slot| {
        let Slot::Buffer(t) = slot else { panic!("{name}: the style network has only buffers") };
        *t = upload(&fixture_value(index, &name, t.dims()), t.dims());
        index += 1;
    });
    net
}

#[test]
fn state_dict_names_and_shapes_match_both_pytorch_layouts() {
    let want = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/kernels_tests/fixtures/style_net_state_dict.txt"
    ))
    .unwrap();
    let mut got = String::new();
    for (tag, layout) in LAYOUTS {
        let mut net = TransformerNet::new(gpu(), layout, ChannelOrder::Rgb).unwrap();
        net.visit("", &mut |name, slot| {
            let Slot::Buffer(t) = slot else { unreachable!() };
            got.push_str(&format!("{tag} {name} {:?}\n", t.dims()));
        });
    }
    assert_eq!(got, want);
}

#[test]
fn network_output_matches_pytorch_in_both_layouts() {
    let f = Fixture::load("style_net");
    for (tag, layout) in LAYOUTS {
        let net = fixture_net(layout, ChannelOrder::Rgb);
        let y = net.forward(&f.tensor("input")).unwrap();
        let key = format!("{tag}.output");
        assert_eq!(y.dims(), f.shape(&key), "{tag}");
        let got = y.to_vec().unwrap();
        let want = f.f64(&key);
        let max_abs = got.iter().zip(&want).map(|(g, w)| (*g as f64 - w).abs()).fold(0.0, f64::max);
        eprintln!(
            "style net {tag}: max abs error {max_abs:.2e} on outputs up to {:.2}",
            want.iter().fold(0.0f64, |m, v| m.max(v.abs()))
        );
        assert_close(&format!("TransformerNet {tag}"), &got, &want, 1e-4, 1e-4);
    }
}

/// Saves a network's state as a safetensors file with `metadata`.
fn save(net: &mut TransformerNet, path: &std::path::Path, metadata: &[(&str, &str)]) {
    let meta: HashMap<String, String> = metadata.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    let bytes = relmobnet::weights::serialize(&relmobnet::weights::state_bytes(net).unwrap(), meta).unwrap();
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn loading_detects_the_layout_and_reads_the_channel_order() {
    let dir = std::env::temp_dir().join(format!("relmobnet-style-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = Fixture::load("style_net");
    for (tag, layout) in LAYOUTS {
        let path = dir.join(format!("{tag}.safetensors"));
        save(&mut fixture_net(layout, ChannelOrder::Rgb), &path, &[("channel_order", "rgb")]);
        let net = relmobnet::weights::load_style_network(gpu(), &path).unwrap();
        assert_eq!((net.upsampling, net.channel_order), (layout, ChannelOrder::Rgb), "{tag}");
        let y = net.forward(&f.tensor("input")).unwrap();
        assert_close(&format!("loaded {tag}"), &y.to_vec().unwrap(), &f.f64(&format!("{tag}.output")), 1e-4, 1e-3);
        // Without metadata each layout gets its source's order.
        save(&mut fixture_net(layout, ChannelOrder::Rgb), &path, &[]);
        let default = if layout == Upsampling::Transposed { ChannelOrder::Bgr } else { ChannelOrder::Rgb };
        assert_eq!(relmobnet::weights::load_style_network(gpu(), &path).unwrap().channel_order, default, "{tag}");
    }
    // A RelMobNet-like file is refused with the converter named; a bad order is named.
    let path = dir.join("other.safetensors");
    let bytes = relmobnet::weights::serialize(
        &[("features.0.0.weight".into(), safetensors::Dtype::F32, vec![1], vec![0; 4])],
        HashMap::new(),
    )
    .unwrap();
    std::fs::write(&path, bytes).unwrap();
    let err = relmobnet::weights::load_style_network(gpu(), &path).err().unwrap().to_string();
    assert!(err.contains("convert_fast_neural_style.py") && err.contains("other.safetensors"), "{err}");
    save(&mut fixture_net(Upsampling::NearestConv, ChannelOrder::Rgb), &path, &[("channel_order", "grb")]);
    let err = relmobnet::weights::load_style_network(gpu(), &path).err().unwrap().to_string();
    assert!(err.contains("\"grb\""), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The fixture network with its output layer scaled into image range (×60, +128), so the
/// wrapper's rounding and clamping act on values across [0, 255] and beyond.
fn image_range_net(order: ChannelOrder) -> TransformerNet {
    let mut net = fixture_net(Upsampling::Transposed, order);
    net.visit("", &mut |name, slot| {
        let Slot::Buffer(t) = slot else { unreachable!() };
        if let Some(kind) = name.strip_prefix("DeconvBlock.4.conv_layer.") {
            let v: Vec<f32> =
                t.to_vec().unwrap().iter().map(|v| if kind == "weight" { v * 60.0 } else { v + 128.0 }).collect();
            *t = upload(&v, t.dims());
        }
    });
    net
}

#[test]
fn rgb8_wrapper_orders_channels_crops_and_rounds() {
    let f = Fixture::load("style_net");
    let (h, w) = (27, 37);
    let x = f.values("input");
    // The fixture's input as RGB8 (values rounded), and the network run on that rounded input.
    let rgb: Vec<u8> =
        (0..h * w).flat_map(|i| (0..3).map(move |c| (i, c))).map(|(i, c)| x[c * h * w + i].round() as u8).collect();
    for order in [ChannelOrder::Rgb, ChannelOrder::Bgr] {
        let net = image_range_net(order);
        let src: [usize; 3] = if order == ChannelOrder::Rgb { [0, 1, 2] } else { [2, 1, 0] };
        let rgb = &rgb;
        let planar: Vec<f32> = src.iter().flat_map(|&s| (0..h * w).map(move |i| rgb[3 * i + s] as f32)).collect();
        let raw = net.forward(&upload(&planar, &[1, 3, h, w])).unwrap();
        let (oh, ow) = (raw.dims()[2], raw.dims()[3]);
        assert!(oh > h && ow > w, "the fixture size makes the network's output larger than its input");
        let raw = raw.to_vec().unwrap();
        let out = net.stylize_rgb8(gpu(), rgb, w, h).unwrap();
        assert_eq!(out.len(), rgb.len());
        let (mut clamped, mut levels) = (0, std::collections::BTreeSet::new());
        for y in 0..h {
            for xx in 0..w {
                for (c, &dst) in src.iter().enumerate() {
                    let v = raw[(c * oh + y) * ow + xx];
                    clamped += !(0.0..=255.0).contains(&v) as usize;
                    let want = v.round().clamp(0.0, 255.0) as u8;
                    let got = out[3 * (y * w + xx) + dst];
                    levels.insert(got);
                    // The same kernels on the same input: bit-identical, so exactly equal.
                    assert_eq!(got, want, "{order:?} pixel ({xx}, {y}) channel {dst} (network value {v})");
                }
            }
        }
        assert!(levels.len() > 100, "outputs span the grey levels ({} distinct)", levels.len());
        assert!(clamped > 0, "some outputs fall outside [0, 255], so clamping is exercised");
    }
}
