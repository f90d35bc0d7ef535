//! Golden tests of the EMA against `$AVDC_GOLDEN_DIR/diffusion` (the real `ema_pytorch` 0.2.3 with
//! AVDC's `EMA(beta=0.999, update_every=10)`, README there).

use crate::diffusion_fixtures;

use avdc_train::ema::{Ema, EmaAction, EmaConfig, EmaState};
use burn::module::{Module, Param};
use burn::tensor::Tensor;
use diffusion_fixtures::{Fixture, assert_close, device, fixture_path, vals};

/// `ema_schedule.json`: for trainer step s (EMA counter before update = s − 1):
/// `n % 10 != 0` → none; `n <= 100` → copy; first later update → copy_then_lerp; else lerp with
/// `decay = min(0.999, 1 − (1 + (s − 101))^(−2/3))` (0 if s − 101 ≤ 0), `lerp_weight = 1 − decay`.
/// Every row is checked: consecutive rows (the shipped set: 1..2000) are replayed in sequence, the
/// far rows (10000, …, 60001) from their counter with `initted = true`. Decays are compared to 1e-15 (the same f64 `pow`).
#[test]
fn golden_ema_schedule() {
    let path = fixture_path("diffusion/ema_schedule.json");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).expect("read"))
        .expect("parse ema_schedule.json");
    let rows = json["rows"].as_array().expect("rows");
    let cfg = EmaConfig::default();
    let mut state = EmaState::default();
    let mut checked = 0;
    let mut first_0999 = None;
    for row in rows {
        let step = row["step"].as_u64().expect("step");
        let before = row["ema_counter_before"]
            .as_u64()
            .expect("ema_counter_before");
        assert_eq!(before, step - 1, "row {step}");
        if state.step != before {
            // A far row: the counter jumped; by then the post-warm-up copy has happened.
            state = EmaState {
                step: before,
                initted: true,
            };
        }
        let plan = cfg.plan(state);
        let want = row["action"].as_str().expect("action");
        let got = match plan.action {
            EmaAction::Skip => "none",
            EmaAction::Copy => "copy",
            EmaAction::CopyThenLerp => "copy_then_lerp",
            EmaAction::Lerp => "lerp",
        };
        assert_eq!(got, want, "step {step}: action");
        assert_eq!(
            row["update"].as_bool(),
            Some(plan.action != EmaAction::Skip),
            "step {step}: update"
        );
        if plan.action != EmaAction::Skip {
            let decay = row["decay"].as_f64().expect("decay");
            let lw = row["lerp_weight"].as_f64().expect("lerp_weight");
            assert!(
                (plan.decay - decay).abs() <= 1e-15,
                "step {step}: decay {} vs {decay}",
                plan.decay
            );
            assert!(
                ((1.0 - plan.decay) - lw).abs() <= 1e-15,
                "step {step}: lerp weight"
            );
            assert_eq!(plan.lerp_weight, lw as f32, "step {step}: f32 lerp weight");
            if decay == 0.999 && first_0999.is_none() {
                first_0999 = Some(step);
            }
        }
        state.step += 1;
        if plan.action == EmaAction::CopyThenLerp {
            state.initted = true;
        }
        checked += 1;
    }
    assert!(checked > 0, "ema_schedule.json has no rows");
    assert_eq!(checked, rows.len());
    assert_eq!(
        first_0999,
        json["first_step_with_decay_0999"].as_u64(),
        "first step with decay 0.999"
    );
}

/// A one-parameter module, like the fixture's `nn.Module` with one 2-d parameter (`[4, 5]`).
#[derive(Module, Debug)]
struct OneParam {
    w: Param<Tensor<2>>,
}

/// `ema_check.safetensors`: `EMA(module)` built when the parameter is `initial`; at trainer step
/// s = 1..N (N = `online`'s first axis; 250 in the shipped set) the online value becomes
/// `online[s−1]`, then `ema.update()`, and the EMA copy must
/// equal `ema[s−1]`: copies during warm-up, `copy_then_lerp` at s = 111, then torch's
/// `lerp_(online, w32)` = `fma(w32, online − ema, ema)` (w32 = f32(1 − decay) < 0.5; torch's
/// vectorised kernel fuses the multiply-add). README tolerance abs 1e-6; on the CPU the match is
/// bit-exact.
#[test]
fn golden_ema_check() {
    let fx = Fixture::open("diffusion/ema_check.safetensors");
    let dev = device();
    let online = OneParam {
        w: Param::from_tensor(fx.t::<2>("initial", &dev)),
    };
    let mut ema = Ema::new(&online, EmaConfig::default());
    let steps = fx.shape("online")[0];
    assert!(steps > 0, "{}: no steps", fx.path.display());
    assert_eq!(fx.shape("ema"), fx.shape("online"), "ema and online shapes");
    assert_eq!(
        fx.shape("online")[1..],
        fx.shape("initial")[..],
        "online[s] has the parameter's shape"
    );
    let mut worst = 0.0f32;
    for s in 1..=steps {
        let online = OneParam {
            w: Param::from_tensor(fx.slice::<2>("online", s - 1, &dev)),
        };
        ema.update(&online).expect("same structure");
        let got = vals(ema.model().w.val());
        let want = fx.slice::<2>("ema", s - 1, &dev);
        worst = worst.max(assert_close(
            &format!("ema step {s}"),
            &got,
            &vals(want),
            1e-6,
        ));
    }
    assert_eq!(
        ema.state(),
        EmaState {
            step: steps as u64,
            // The post-warm-up copy (README: at s = 111) happened within the N steps.
            initted: (0..steps as u64).any(|n| {
                EmaConfig::default()
                    .plan(EmaState {
                        step: n,
                        initted: false,
                    })
                    .action
                    == EmaAction::CopyThenLerp
            })
        }
    );
    eprintln!("EMA max abs diff over {steps} steps: {worst:e}");
}
