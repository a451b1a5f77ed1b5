use super::*;

#[test]
fn max_tensors_is_the_deepest_semantic_transformer() {
    let mut cfg = crate::ModelConfig::cpu(ModelKind::Transformer)
        .with_state(StateKind::Semantic { modes: 8 });
    if let ModelConfig::Transformer(t) = &mut cfg {
        t.layers = MAX_LAYERS;
    }
    cfg.validate().unwrap();
    assert_eq!(cfg.tensor_shapes().len() + slow::TENSORS.len(), MAX_TENSORS);
}

#[test]
fn f16_round_trips_and_special_values() {
    for v in [
        0.0f32,
        -0.0,
        1.0,
        -2.5,
        65504.0,
        6.1035156e-5,
        5.9604645e-8,
        0.33325195,
    ] {
        assert_eq!(f16_to_f32(f32_to_f16(v)), v, "{v}");
    }
    assert!(f16_to_f32(0x7c00).is_infinite());
    assert!(f16_to_f32(0x7e00).is_nan());
    assert_eq!(f16_to_f32(0x3c00), 1.0);
    assert_eq!(f16_to_f32(0xc000), -2.0);
    assert_eq!(f16_to_f32(0x0001), 5.9604645e-8);
    assert_eq!(f32_to_f16(1e6), 0x7c00);
    // every half converts back to itself
    for h in 0u16..0x7c00 {
        assert_eq!(f32_to_f16(f16_to_f32(h)), h, "{h:#x}");
    }
}
