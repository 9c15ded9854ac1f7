//! Side-by-side timing with smplx's `bench2.py`: the same workloads (full-size model, batch 1,
//! 8 and 64, forward and forward+gradient of `sum(W_v * vertices) + sum(W_j * joints24)`) and
//! the same contention-aware method (bursts of runs, each burst started when other processes
//! use less than 10% of a core or after 60 s; report the best burst median and the overall
//! median). Prints one line per configuration in bench2.py's format.
//!
//! `cargo bench -p mocap-smpl --bench timing [-- BURSTS]` (default 5 bursts).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use mocap_smpl::{BodyModel, ForwardInput, Pose, Workspace};

#[path = "support/workload.rs"]
mod workload;

/// (total busy jiffies of the machine, jiffies of this process).
fn jiffies() -> Option<(u64, u64)> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let vals: Vec<u64> =
        stat.lines().next()?.split_whitespace().skip(1).filter_map(|x| x.parse().ok()).collect();
    let busy = vals.iter().sum::<u64>() - vals.get(3)? - vals.get(4)?;
    let me = std::fs::read_to_string("/proc/self/stat").ok()?;
    let f: Vec<&str> = me.rsplit(')').next()?.split_whitespace().collect();
    Some((busy, f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?))
}

/// Cores used by other processes over 0.25 s (0 if /proc is unavailable).
fn busy_other() -> f64 {
    let (Some((b0, m0)), dt) = (jiffies(), 0.25) else { return 0.0 };
    std::thread::sleep(Duration::from_secs_f64(dt));
    let Some((b1, m1)) = jiffies() else { return 0.0 };
    ((b1 - b0) as f64 - (m1 - m0) as f64) / 100.0 / dt
}

fn wait_quiet() -> f64 {
    let t0 = Instant::now();
    let mut u = busy_other();
    while u > 0.10 && t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_secs(1));
        u = busy_other();
    }
    u
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn main() {
    let bursts: usize = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(5).max(1);
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/full_model.npz");
    let model = BodyModel::from_npz(&path).expect("full_model.npz");
    let nv = model.num_vertices();
    let cfgs: Vec<(workload::Workload, bool)> =
        workload::workloads(nv).into_iter().flat_map(|w| [(w.clone(), false), (w, true)]).collect();
    let runs = |b: usize| match b {
        1 => 100,
        8 => 50,
        _ => 12,
    };
    let mut ws = Workspace::new();
    let mut times: Vec<Vec<Vec<f64>>> = vec![Vec::new(); cfgs.len()];
    let mut loads: Vec<Vec<f64>> = vec![Vec::new(); cfgs.len()];
    for _ in 0..bursts {
        for (ci, (c, grad)) in cfgs.iter().enumerate() {
            let u = wait_quiet();
            let input =
                ForwardInput::new(c.batch, &c.betas, Pose::Full(&c.pose)).with_transl(&c.transl);
            let run = |ws: &mut Workspace| {
                model.forward(&input, ws).expect("forward");
                if *grad {
                    model.vjp(ws, Some(&c.gv), Some(&c.gj)).expect("vjp");
                }
            };
            for _ in 0..5 {
                run(&mut ws);
            }
            let mut ts = Vec::with_capacity(runs(c.batch));
            for _ in 0..runs(c.batch) {
                let t0 = Instant::now();
                run(&mut ws);
                ts.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            times[ci].push(ts);
            loads[ci].push(u);
        }
    }
    println!("mocap-smpl f32, {} rayon threads", rayon::current_num_threads());
    for (ci, (c, grad)) in cfgs.iter().enumerate() {
        let best = times[ci].iter_mut().map(|b| median(b)).fold(f64::INFINITY, f64::min);
        let mut all: Vec<f64> = times[ci].iter().flatten().copied().collect();
        let overall = median(&mut all);
        let p10 = all[all.len() / 10];
        let mode = if *grad { "forward+backward" } else { "forward" };
        println!(
            "B={:3} {:17} best-burst median {:8.3} ms | overall median {:8.3} | p10 {:8.3} | {:8.1} meshes/s | {:6.2} Mvert/s | other load {:.2}",
            c.batch,
            mode,
            best,
            overall,
            p10,
            c.batch as f64 / best * 1e3,
            (c.batch * nv) as f64 / best * 1e-3,
            loads[ci].iter().copied().fold(0.0, f64::max),
        );
    }
}
