//! The calibration study with simulated participants (NU / UU / CU).
//!
//! `cargo run --release -p uupl-sim --example calibration -- [trials] [--hand-tuned]`
//! (fitted kernel widths by default; `--hand-tuned` for the thermal task's hand-tuned
//! `gamma` with the paper's queries).

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let trials: usize = std::env::args()
        .nth(1)
        .filter(|a| !a.starts_with("--"))
        .map_or(Ok(3), |s| s.parse())?;
    let widths = if std::env::args().any(|a| a == "--hand-tuned") {
        uupl_sim::Widths::HandTuned(uupl_sim::settings(&uupl_sim::Thermal))
    } else {
        uupl_sim::Widths::Fitted
    };
    let res = uupl_sim::calibration_study(&uupl_sim::PARTICIPANT_CUTS, trials, 20, 0, widths)?;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    for r in &res {
        println!(
            "cuts {:?}: NU {:.3} UU {:.3} CU {:.3}  u = {:.3?}",
            r.cuts,
            mean(&r.nu),
            mean(&r.uu),
            mean(&r.cu),
            r.calibrated
        );
    }
    let all = |f: fn(&uupl_sim::ParticipantResult) -> &Vec<f64>| {
        mean(&res.iter().map(|r| mean(f(r))).collect::<Vec<_>>())
    };
    println!(
        "mean over participants: NU {:.3} UU {:.3} CU {:.3}",
        all(|r| &r.nu),
        all(|r| &r.uu),
        all(|r| &r.cu)
    );
    Ok(())
}
