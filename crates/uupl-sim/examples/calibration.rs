//! The calibration study with simulated participants (NU / UU / CU).
//!
//! `cargo run --release -p uupl-sim --example calibration -- [trials]`

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let trials: usize = std::env::args().nth(1).map_or(Ok(3), |s| s.parse())?;
    let res = uupl_sim::calibration_study(&uupl_sim::PARTICIPANT_CUTS, trials, 20, 0)?;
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
