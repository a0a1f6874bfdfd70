//! Tests of the networks: shapes, gradients and the acting network's layout.

use super::*;
use armrl_proto::FrameShape;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::relu;
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};

fn host(data: Vec<f32>, n: usize, height: usize, width: usize, channels: usize) -> Images {
    Images {
        data: data.into(),
        n,
        height,
        width,
        channels,
    }
}

/// The tensor library's own spatial softmax of NCHW maps, for reference.
fn spatial_softmax_nchw(x: Tensor<4>) -> Tensor<2> {
    let [b, c, h, w] = x.dims();
    let device = x.device();
    let coord = |n: usize, i: usize| -1.0 + 2.0 * i as f32 / (n - 1) as f32;
    let xs: Vec<f32> = (0..h * w).map(|k| coord(w, k % w)).collect();
    let ys: Vec<f32> = (0..h * w).map(|k| coord(h, k / w)).collect();
    let pos_x = Tensor::<2>::from_data(TensorData::new(xs, [1, h * w]), &device);
    let pos_y = Tensor::<2>::from_data(TensorData::new(ys, [1, h * w]), &device);
    let p = softmax(x.reshape([b * c, h * w]), 1);
    let ex = (p.clone() * pos_x).sum_dim(1).reshape([b, c]);
    let ey = (p * pos_y).sum_dim(1).reshape([b, c]);
    Tensor::cat(vec![ex, ey], 1)
}

#[test]
fn a_run_gets_an_encoder_only_when_its_steps_carry_frames_that_fit_it() {
    let ctx = |frame: FrameShape| armrl_proto::RunContext {
        run_id: "t".into(),
        shape: armrl_proto::ipc::RunShape {
            n_actors: 1,
            step_buffer: 8,
        },
        spec: armrl_proto::EnvSpec {
            obs_dim: 21,
            action_dim: 7,
            frame,
        },
        batch_size: 4,
        frame_stack: 3,
        policy_hidden: vec![8],
        policy_encoder: Some(ConvSpec {
            channels: 32,
            kernel: 3,
            strides: vec![2, 2, 2, 1],
        }),
        policy_log_std_bounds: [-10.0, 2.0],
        algorithm: armrl_proto::Algorithm::Sac,
        fragment_steps: 0,
    };
    // A state task ignores the configured encoder.
    let state = PolicyShape::of_run(&ctx(FrameShape::NONE)).unwrap();
    assert!(state.conv.is_none() && state.stack_bytes() == 0);
    assert_eq!(state.features(), 21);
    // 160×90 frames, 3 stacked: 9 input channels, 64 features beside the state.
    let rgb = |width, height| FrameShape {
        width,
        height,
        channels: 3,
    };
    let visual = PolicyShape::of_run(&ctx(rgb(160, 90))).unwrap();
    assert_eq!(visual.encoder().unwrap().in_channels, 9);
    assert_eq!(visual.features(), 21 + 64);
    assert_eq!(visual.stack_bytes(), 3 * 160 * 90 * 3);
    // Too small for four layers: refused with the sizes named.
    let err = PolicyShape::of_run(&ctx(rgb(16, 9)))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("16x9") && err.contains("[2, 2, 2, 1]"),
        "{err}"
    );
}

#[test]
fn the_spatial_softmax_finds_where_a_channel_fires() {
    // A 1×1 identity convolution, so the features are the spatial softmax of the image.
    let l = crate::conv::layers(5, 9, 1, 1, 1, &[1]);
    let identity = vec![(vec![1.0], vec![0.0])];
    // One 5 × 9 map that is 0 but for a spike at row 1, column 6.
    let mut map = vec![0.0f32; 5 * 9];
    map[9 + 6] = 50.0;
    let v = crate::conv::forward(&l, &identity, &map, 1, 1, None);
    // x of column 6 of 9: -1 + 2·6/8 = 0.5; y of row 1 of 5: -1 + 2·1/4 = -0.5.
    assert!(
        (v[0] - 0.5).abs() < 1e-4 && (v[1] + 0.5).abs() < 1e-4,
        "{v:?}"
    );
    // A flat map has its expectation in the middle.
    let v = crate::conv::forward(&l, &identity, &[1.0; 45], 1, 1, None);
    assert!(v[0].abs() < 1e-5 && v[1].abs() < 1e-5, "{v:?}");
}

#[test]
fn the_published_encoder_maps_a_160x90_image_to_64_features() {
    let shape = EncoderShape {
        in_channels: 3,
        height: 90,
        width: 160,
        channels: 32,
        kernel: 3,
        strides: vec![2, 2, 2, 1],
    };
    // 90×160 → 44×79 → 21×39 → 10×19 → 8×17.
    assert_eq!(shape.output_size(), Some((8, 17)));
    let device = Device::flex();
    let enc = ImageEncoder::new(&shape, &device).unwrap();
    let x = host(vec![0.5; 2 * 3 * 90 * 160], 2, 90, 160, 3);
    assert_eq!(enc.encode(&x, &device).dims(), [2, 64]);
    let tiny = EncoderShape {
        height: 9,
        width: 9,
        ..shape
    };
    assert!(tiny.output_size().is_none(), "too small for four layers");
}

#[test]
fn the_encoder_is_the_tensor_librarys_convolutions_forward_and_backward() {
    // Same weights, same images: the features and every weight's gradient of a loss
    // Σ f ⊙ r equal those of burn's conv2d (NCHW), ReLU and autodiff.
    let device = Device::flex().autodiff();
    device.seed(7);
    let shape = EncoderShape {
        in_channels: 3,
        height: 13,
        width: 17,
        channels: 4,
        kernel: 3,
        strides: vec![2, 1],
    };
    let enc = ImageEncoder::new(&shape, &device).unwrap();
    let (b, h, w, c) = (2, 13, 17, 3);
    let data: Vec<f32> = (0..b * h * w * c)
        .map(|i| ((i * 37) % 17) as f32 / 17.0)
        .collect();
    let r: Vec<f32> = (0..b * 8).map(|i| ((i * 5) % 7) as f32 - 3.0).collect();
    let r = matrix(&r, b, 8, &device);

    let theirs = {
        let mut x = Tensor::<4>::from_data(TensorData::new(data.clone(), [b, h, w, c]), &device)
            .permute([0, 3, 1, 2]);
        for (i, conv) in enc.convs().iter().enumerate() {
            if i > 0 {
                x = relu(x);
            }
            x = conv.forward(x);
        }
        spatial_softmax_nchw(x)
    };
    let tape = enc.encode_train(&host(data, b, h, w, c), &device);
    let diff = (tape.features.clone() - theirs.clone())
        .abs()
        .max()
        .into_scalar::<f32>();
    assert!(diff < 1e-5, "features differ by {diff}");

    let g_theirs = (theirs * r.clone()).sum().backward();
    let g_ours = (tape.features.clone() * r).sum().backward();
    let mut ours = GradientsParams::new();
    enc.gradients(&tape, &g_ours, &mut ours);
    for conv in enc.convs() {
        let want = conv.weight.val().grad(&g_theirs).unwrap();
        let got = ours.get::<4>(conv.weight.id).unwrap();
        let scale = want.clone().abs().max().into_scalar::<f32>();
        let diff = (got - want).abs().max().into_scalar::<f32>();
        assert!(
            diff < 1e-4 * scale.max(1.0),
            "weight gradient differs by {diff}"
        );
        let b = conv.bias.as_ref().unwrap();
        let want = b.val().grad(&g_theirs).unwrap();
        let got = ours.get::<1>(b.id).unwrap();
        let diff = (got - want).abs().max().into_scalar::<f32>();
        assert!(diff < 1e-4, "bias gradient differs by {diff}");
    }
}

#[test]
fn the_encoder_learns_where_a_bright_square_is() {
    // Regress the square's column from 16×16 images through encoder + linear head: the
    // gradient must reach the convolutions through the spatial softmax.
    let device = Device::flex().autodiff();
    device.seed(1);
    let shape = EncoderShape {
        in_channels: 1,
        height: 16,
        width: 16,
        channels: 8,
        kernel: 3,
        strides: vec![1, 1],
    };
    #[derive(Module, Debug)]
    struct Head {
        enc: ImageEncoder,
        out: Linear,
    }
    let mut model = Head {
        enc: ImageEncoder::new(&shape, &device).unwrap(),
        out: LinearConfig::new(16, 1).init(&device),
    };
    let b = 32;
    let mut data = vec![0.0f32; b * 256];
    let mut target = vec![0.0f32; b];
    for i in 0..b {
        let col = 2 + (i * 5) % 11;
        let row = 2 + (i * 3) % 11;
        for r in row..row + 3 {
            for c in col..col + 3 {
                data[i * 256 + r * 16 + c] = 1.0;
            }
        }
        target[i] = (col as f32 + 1.0) / 8.0 - 1.0;
    }
    let x = host(data, b, 16, 16, 1);
    let y = matrix(&target, b, 1, &device);
    let mut opt = AdamConfig::new().init();
    let loss_of = |m: &Head| {
        (m.out.forward(m.enc.encode(&x, &device)) - y.clone())
            .powi_scalar(2)
            .mean()
    };
    let first = loss_of(&model).into_scalar::<f32>();
    for _ in 0..200 {
        let tape = model.enc.encode_train(&x, &device);
        let l = (model.out.forward(tape.features.clone()) - y.clone())
            .powi_scalar(2)
            .mean();
        let mut autodiff = l.backward();
        let mut grads = GradientsParams::from_module(&mut autodiff, &model);
        model.enc.gradients(&tape, &autodiff, &mut grads);
        model = opt.step(3e-3, model, grads);
    }
    let last = loss_of(&model).into_scalar::<f32>();
    assert!(last < 0.2 * first, "loss {first} -> {last}");
}
