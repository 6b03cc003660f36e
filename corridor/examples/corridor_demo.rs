//! The corridor on a built-in example (what `make demo` runs until the executor lands): a
//! 50-step reach-and-lower chunk, its anchors, its corridor, and the run-time monitor on the
//! planned path and on a path blocked by an obstacle halfway.
use corridor::{corridor_loss, AnchorSelector, CorridorMonitor, LossConfig, MonitorConfig, SelectionMode, Verdict, V3};

fn main() {
    // 30 steps forward at 8 mm/step, decelerating, then 20 steps down at 4 mm/step
    let dp: Vec<V3> = (0..50)
        .map(|i| if i < 30 { [0.008 * (1.0 - i as f64 / 60.0), 0.001, 0.0] } else { [0.0005, 0.0, -0.004] })
        .collect();
    let mut sel = AnchorSelector::new();
    let s = match sel.select(&dp, 3, SelectionMode::Rdp { epsilon: 0.001 }) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    };
    println!("chunk: T = 50 steps of 50 ms; K = 3 anchors");
    println!("anchors (0-based steps): {:?}  worst-case polyline error {:.2} mm over {} RDP candidates", s.indices(), s.max_error * 1e3, s.candidates);
    let anchors: Vec<V3> = s.indices().iter().map(|&i| dp[i as usize]).collect();

    // training view: a prediction that wobbles around the ground truth
    let pred: Vec<V3> = dp.iter().enumerate().map(|(i, d)| [d[0], d[1] + 0.002 * ((i as f64) * 0.7).sin(), d[2]]).collect();
    let mut g = vec![[0.0; 3]; 50];
    let l = corridor_loss(&pred, &dp, s.indices(), &LossConfig::default(), Some(&mut g), None).unwrap_or_default();
    println!("training: δ(A) = {:.2} mm, δ(Ã) = {:.2} mm, L_buf = {:.4} mm, L_cons = {:.3e} m²", l.delta_gt * 1e3, l.delta_pred * 1e3, l.l_buf * 1e3, l.l_cons);

    // run-time view
    let Ok(mut mon) = CorridorMonitor::new(MonitorConfig::default()) else { return };
    for (name, block_at) in [("planned path", usize::MAX), ("blocked at step 20", 20)] {
        let a = match mon.load(&dp, &anchors, 0, [0.4, 0.0, 0.3]) {
            Ok(a) => a,
            Err(e) => {
                eprintln!("chunk rejected: {e}");
                std::process::exit(1);
            }
        };
        let mut p = [0.4, 0.0, 0.3];
        let mut verdicts = String::new();
        let mut stop_at = None;
        for (i, d) in dp.iter().enumerate() {
            if i < block_at {
                p = [p[0] + d[0], p[1] + d[1], p[2] + d[2]];
            }
            let Ok(c) = mon.observe(p) else { break };
            verdicts.push(match c.verdict {
                Verdict::Inside => '.',
                Verdict::Outside { .. } => 'o',
                Verdict::Sustained => 'X',
            });
            if c.verdict == Verdict::Sustained && stop_at.is_none() {
                stop_at = Some(i);
            }
        }
        println!("run-time, {name}: δ_chunk = {:.2} mm, tolerance {:.2} mm", a.delta * 1e3, a.tolerance * 1e3);
        println!("  {verdicts}");
        match stop_at {
            Some(i) => println!("  sustained violation at step {i}: the executor would stop and hold"),
            None => println!("  inside the corridor throughout"),
        }
        mon.reset();
    }
    println!("(the full pipeline — executor, policy, MuJoCo arm — is not wired into `make demo` yet; see README)");
}
