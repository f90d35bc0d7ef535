//! T5 v1.1 (gated-GELU) has no golden fixture, so the burn encoder is checked against a direct f64 transcription of
//! HF `T5EncoderModel` with `DenseGatedActDense`, on random weights, a sequence long enough for logarithmic and
//! saturated position buckets, and heads·d_kv ≠ d_model:
//!
//! ```text
//! h = shared[ids]; bias[h,q,k] = rel_bias[bucket(k − q), h] + (mask[k] == 0 ? finfo.min : 0)
//! per block: n = rms(h)·w; h += o(softmax(q(n)·k(n)ᵀ + bias)·v(n))          (no 1/√d)
//!            n = rms(h)·w; h += wo(gelu_new(wi_0(n)) · wi_1(n))
//! out = rms(h)·w_final
//! ```

use std::collections::HashMap;

use avdc_text::weights::{Init, ParamSource, RandomSource};
use avdc_text::{T5Config, T5EncoderModel, TokenBatch, relative_position_bucket};
use burn::tensor::Device;

/// Records every parameter it hands out, so the reference can read them by HF name.
struct Recording {
    inner: RandomSource,
    params: HashMap<String, Vec<f32>>,
}

impl ParamSource for Recording {
    fn fetch(&mut self, name: &str, shape: &[usize], init: Init) -> avdc_text::Result<Vec<f32>> {
        // Norm gains are perturbed away from 1 so a wrong norm shows.
        let init = if init == Init::Ones {
            Init::Normal(0.3)
        } else {
            init
        };
        let mut v = self.inner.fetch(name, shape, init)?;
        if name.ends_with("layer_norm.weight") {
            v.iter_mut().for_each(|x| *x += 1.0);
        }
        self.params.insert(name.to_string(), v.clone());
        Ok(v)
    }
}

/// `y = x · Wᵀ` with W `[out, in]` row-major.
fn linear(x: &[f64], w: &[f32], d_in: usize, d_out: usize) -> Vec<f64> {
    let rows = x.len() / d_in;
    let mut y = vec![0.0; rows * d_out];
    for r in 0..rows {
        for o in 0..d_out {
            y[r * d_out + o] = (0..d_in)
                .map(|i| x[r * d_in + i] * w[o * d_in + i] as f64)
                .sum();
        }
    }
    y
}

fn rms(x: &[f64], w: &[f32], d: usize, eps: f64) -> Vec<f64> {
    let mut y = x.to_vec();
    for row in y.chunks_mut(d) {
        let ms = row.iter().map(|v| v * v).sum::<f64>() / d as f64;
        let s = 1.0 / (ms + eps).sqrt();
        row.iter_mut()
            .zip(w)
            .for_each(|(v, g)| *v = *v * s * *g as f64);
    }
    y
}

fn gelu_new(x: f64) -> f64 {
    0.5 * x * (1.0 + ((2.0 / std::f64::consts::PI).sqrt() * (x + 0.044715 * x.powi(3))).tanh())
}

fn reference(cfg: &T5Config, p: &HashMap<String, Vec<f32>>, ids: &[u32], mask: &[u32]) -> Vec<f64> {
    let (d, h, dkv, f, l) = (cfg.d_model, cfg.num_heads, cfg.d_kv, cfg.d_ff, ids.len());
    let inner = h * dkv;
    let shared = &p["shared.weight"];
    let mut x: Vec<f64> = ids
        .iter()
        .flat_map(|&t| {
            shared[t as usize * d..(t as usize + 1) * d]
                .iter()
                .map(|&v| v as f64)
        })
        .collect();
    let rel = &p["encoder.block.0.layer.0.SelfAttention.relative_attention_bias.weight"];
    let bias = |hh: usize, q: usize, k: usize| {
        let b = relative_position_bucket(
            k as i64 - q as i64,
            cfg.relative_attention_num_buckets,
            cfg.relative_attention_max_distance,
        );
        rel[b * h + hh] as f64 + if mask[k] == 0 { f32::MIN as f64 } else { 0.0 }
    };
    let eps = cfg.layer_norm_epsilon;
    for i in 0..cfg.num_layers {
        let a = format!("encoder.block.{i}.layer.0");
        let n = rms(&x, &p[&format!("{a}.layer_norm.weight")], d, eps);
        let q = linear(&n, &p[&format!("{a}.SelfAttention.q.weight")], d, inner);
        let k = linear(&n, &p[&format!("{a}.SelfAttention.k.weight")], d, inner);
        let v = linear(&n, &p[&format!("{a}.SelfAttention.v.weight")], d, inner);
        let mut att = vec![0.0; l * inner];
        for hh in 0..h {
            for qi in 0..l {
                let s: Vec<f64> = (0..l)
                    .map(|ki| {
                        (0..dkv)
                            .map(|j| q[qi * inner + hh * dkv + j] * k[ki * inner + hh * dkv + j])
                            .sum::<f64>()
                            + bias(hh, qi, ki)
                    })
                    .collect();
                let m = s.iter().cloned().fold(f64::MIN, f64::max);
                let e: Vec<f64> = s.iter().map(|z| (z - m).exp()).collect();
                let z: f64 = e.iter().sum();
                for j in 0..dkv {
                    att[qi * inner + hh * dkv + j] = (0..l)
                        .map(|ki| e[ki] / z * v[ki * inner + hh * dkv + j])
                        .sum();
                }
            }
        }
        let o = linear(&att, &p[&format!("{a}.SelfAttention.o.weight")], inner, d);
        x.iter_mut().zip(&o).for_each(|(a, b)| *a += b);
        let m = format!("encoder.block.{i}.layer.1");
        let n = rms(&x, &p[&format!("{m}.layer_norm.weight")], d, eps);
        let g = linear(&n, &p[&format!("{m}.DenseReluDense.wi_0.weight")], d, f);
        let u = linear(&n, &p[&format!("{m}.DenseReluDense.wi_1.weight")], d, f);
        let hidden: Vec<f64> = g.iter().zip(&u).map(|(a, b)| gelu_new(*a) * b).collect();
        let y = linear(&hidden, &p[&format!("{m}.DenseReluDense.wo.weight")], f, d);
        x.iter_mut().zip(&y).for_each(|(a, b)| *a += b);
    }
    rms(&x, &p["encoder.final_layer_norm.weight"], d, eps)
}

#[test]
fn t5_v1_1_gated_gelu_matches_a_direct_transcription() {
    let cfg = T5Config {
        vocab_size: 120,
        d_model: 24,
        d_kv: 10,
        num_heads: 3,
        d_ff: 40,
        num_layers: 2,
        relative_attention_max_distance: 20,
        ..T5Config::t5_v1_1_base()
    };
    let mut src = Recording {
        inner: RandomSource::new(21),
        params: HashMap::new(),
    };
    let model = T5EncoderModel::from_source(cfg.clone(), &mut src, &Device::flex()).unwrap();
    // Two rows of 40 tokens (offsets up to ±39 reach the log and saturated buckets); the second is half padding.
    let l = 40;
    let ids: Vec<Vec<u32>> = vec![
        (0..l).map(|i| (i * 7 % 119 + 1) as u32).collect(),
        (0..l)
            .map(|i| if i < 20 { (i * 5 % 119 + 1) as u32 } else { 0 })
            .collect(),
    ];
    let mask: Vec<Vec<u32>> = vec![vec![1; l], (0..l).map(|i| (i < 20) as u32).collect()];
    let got: Vec<f32> = model
        .forward(&TokenBatch::new(ids.clone(), mask.clone()).unwrap())
        .unwrap()
        .into_data()
        .try_into_vec_as::<f32>()
        .unwrap();
    let mut worst = 0.0f64;
    for r in 0..2 {
        let want = reference(&cfg, &src.params, &ids[r], &mask[r]);
        for (a, b) in got[r * l * cfg.d_model..(r + 1) * l * cfg.d_model]
            .iter()
            .zip(&want)
        {
            worst = worst.max((*a as f64 - b).abs());
        }
    }
    eprintln!("gated T5 vs f64 reference max abs diff: {worst:e}");
    assert!(
        worst < 1e-4,
        "gated T5 vs f64 reference max abs diff {worst}"
    );
}
