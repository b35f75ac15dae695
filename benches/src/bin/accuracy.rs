//! The accuracy matrix: every traffic-sim preset × seeds × camera resolutions × detector noise
//! levels through the whole pipeline as `traffic-net demo` runs it (simulated detector, tracker,
//! BEV, states, counting, hand calibration), scored against the simulator's truth, written as
//! one table (markdown + CSV) and one row per run.
//!
//! ```text
//! cargo run --release -p benches --bin accuracy -- --seeds 10 --out accuracy
//! cargo run --release -p benches --bin accuracy -- --seed-list 7,11 --scenes curved --noise demo
//! cargo run --release -p benches --bin accuracy -- --seeds 3 --resolutions 640x360 --noise demo --detect-every 1,2,3,4
//! ```
//!
//! With several `--detect-every` strides a second table gives each stride's cost against
//! stride 1: per-seed differences of speed MAE and MOTA (the same scene and seed, so the
//! difference is the stride's, not the traffic's), medians and worst over seeds.
//!
//! Seeds are drawn at random per run unless given (`--seed-list`), and printed so a table can be
//! reproduced. Every change to tracking, BEV or the states is judged by this table.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Parser;
use rayon::prelude::*;
use traffic_net::demo::{DemoOptions, DemoReport, DemoScene, EventScore, run_demo};
use traffic_net::pipeline::Progress;

#[derive(Debug, Parser)]
#[command(
    about = "Accuracy of the pipeline on traffic-sim scenes: presets × seeds × \
    resolutions × noise levels, one table"
)]
struct Args {
    /// Seeds per scene, drawn at random (ignored with --seed-list).
    #[arg(long, default_value_t = 10)]
    seeds: usize,
    /// The seeds to run, comma-separated (instead of random ones).
    #[arg(long, value_delimiter = ',')]
    seed_list: Vec<u64>,
    /// Scenes: urban-straight, intersection, curved, motorway (comma-separated).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "urban-straight,intersection,curved,motorway"
    )]
    scenes: Vec<String>,
    /// Camera resolutions WxH (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "1280x720,640x360")]
    resolutions: Vec<String>,
    /// Detector noise levels: demo (the demo's), hard (more jitter, misses, false positives).
    #[arg(long, value_delimiter = ',', default_value = "demo,hard")]
    noise: Vec<String>,
    /// Detection strides (comma-separated): the detector sees every n-th frame, the tracker
    /// predicts the others (`traffic-net run --detect-every`).
    #[arg(long, value_delimiter = ',', default_value = "1")]
    detect_every: Vec<u64>,
    /// Frames per run (default 900 = 30 s at 30 fps, 36 s of the 25 fps motorway).
    #[arg(long, default_value_t = 900)]
    frames: u64,
    /// Output folder: accuracy.md, accuracy.csv (one row per group), runs.csv (one row per
    /// run) and samples.csv (every scored vehicle frame).
    #[arg(long, default_value = "accuracy")]
    out: PathBuf,
    /// Runs at a time (default: the number of cores).
    #[arg(long)]
    jobs: Option<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Noise {
    Demo,
    Hard,
}

impl Noise {
    fn name(self) -> &'static str {
        match self {
            Noise::Demo => "demo",
            Noise::Hard => "hard",
        }
    }

    /// (miss rate, jitter px, class confusion, false positives per frame).
    fn detector(self) -> (f64, f64, f64, f64) {
        match self {
            // DemoOptions' defaults.
            Noise::Demo => (0.05, 1.0, 0.05, 0.05),
            // A weaker detector: three times the misses, 2.5 px jitter, twice the confusion,
            // a false positive every other frame.
            Noise::Hard => (0.15, 2.5, 0.10, 0.5),
        }
    }
}

#[derive(Debug, Clone)]
struct Case {
    scene_name: String,
    scene: DemoScene,
    size: [u32; 2],
    noise: Noise,
    seed: u64,
    detect_every: u64,
}

struct Outcome {
    case: Case,
    report: DemoReport,
    seconds: f64,
}

fn scene(name: &str) -> Result<DemoScene> {
    Ok(match name {
        "urban-straight" => DemoScene::UrbanStraight,
        "intersection" => DemoScene::Intersection,
        "curved" => DemoScene::Curved,
        "motorway" => DemoScene::Motorway,
        other => {
            bail!("unknown scene {other:?}: use urban-straight, intersection, curved or motorway")
        }
    })
}

fn resolution(text: &str) -> Result<[u32; 2]> {
    let (w, h) = text
        .split_once('x')
        .with_context(|| format!("resolution {text:?} is not WxH, e.g. 1280x720"))?;
    let parse = |v: &str| -> Result<u32> {
        let n: u32 = v
            .parse()
            .with_context(|| format!("resolution {text:?}: {v:?} is not a whole number"))?;
        if !(64..=8192).contains(&n) {
            bail!("resolution {text:?}: {n} is outside 64…8192 pixels");
        }
        Ok(n)
    };
    Ok([parse(w)?, parse(h)?])
}

fn noise(name: &str) -> Result<Noise> {
    match name {
        "demo" => Ok(Noise::Demo),
        "hard" => Ok(Noise::Hard),
        other => bail!("unknown noise level {other:?}: use demo or hard"),
    }
}

fn run_case(case: &Case, frames: u64) -> Result<Outcome> {
    let out = tempfile::tempdir().context("temporary output folder")?;
    let (miss_rate, jitter_px, class_confusion, false_positives_per_frame) = case.noise.detector();
    let options = DemoOptions {
        scene: case.scene,
        seed: case.seed,
        frames: Some(frames),
        image_size: Some(case.size),
        out_dir: Some(out.path().to_path_buf()),
        videos: false,
        render: false,
        progress: Progress::Quiet,
        miss_rate,
        jitter_px,
        class_confusion,
        false_positives_per_frame,
        detect_every: case.detect_every,
        ..DemoOptions::default()
    };
    let start = Instant::now();
    let report = run_demo(&options, Arc::new(AtomicBool::new(false))).with_context(|| {
        format!(
            "{} seed {} {}x{} noise {} stride {}",
            case.scene_name,
            case.seed,
            case.size[0],
            case.size[1],
            case.noise.name(),
            case.detect_every
        )
    })?;
    Ok(Outcome {
        case: case.clone(),
        report,
        seconds: start.elapsed().as_secs_f64(),
    })
}

fn median(values: &mut [f64]) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn max(values: &[f64]) -> f64 {
    values
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(f64::NAN, f64::max)
}

/// Pooled precision and recall of a state over runs, with the episode totals.
#[derive(Default, Clone, Copy)]
struct Pooled {
    ours: usize,
    truth: usize,
    ours_matched: usize,
    truth_matched: usize,
}

impl Pooled {
    fn add(&mut self, e: &EventScore) {
        self.ours += e.ours;
        self.truth += e.truth;
        self.ours_matched += e.ours_matched;
        self.truth_matched += e.truth_matched;
    }

    fn precision(&self) -> f64 {
        if self.ours == 0 {
            1.0
        } else {
            self.ours_matched as f64 / self.ours as f64
        }
    }

    fn recall(&self) -> f64 {
        if self.truth == 0 {
            1.0
        } else {
            self.truth_matched as f64 / self.truth as f64
        }
    }

    fn cell(&self) -> String {
        format!(
            "{:.2}/{:.2} ({}/{})",
            self.precision(),
            self.recall(),
            self.ours,
            self.truth
        )
    }
}

/// Counting error of a run: Σ|counted − truth| over lines and directions, and Σ truth.
fn count_error(r: &DemoReport) -> (u64, u64) {
    r.counts.iter().fold((0, 0), |(e, t), c| {
        (e + c.counted.abs_diff(c.truth), t + c.truth)
    })
}

fn main() -> Result<()> {
    let args = Args::parse();
    let seeds: Vec<u64> = if args.seed_list.is_empty() {
        use rand::Rng;
        let mut rng = rand::rng();
        (0..args.seeds)
            .map(|_| rng.random_range(1..100_000))
            .collect()
    } else {
        args.seed_list.clone()
    };
    if seeds.is_empty() {
        bail!("no seeds: give --seeds N (N ≥ 1) or --seed-list");
    }
    let mut cases = Vec::new();
    for name in &args.scenes {
        let s = scene(name)?;
        for res in &args.resolutions {
            let size = resolution(res)?;
            for level in &args.noise {
                let n = noise(level)?;
                for &seed in &seeds {
                    for &detect_every in &args.detect_every {
                        if detect_every == 0 {
                            bail!("--detect-every 0: give strides of at least 1 frame");
                        }
                        cases.push(Case {
                            scene_name: name.clone(),
                            scene: s,
                            size,
                            noise: n,
                            seed,
                            detect_every,
                        });
                    }
                }
            }
        }
    }
    let seed_text = seeds
        .iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(",");
    eprintln!(
        "{} runs of {} frames, seeds {seed_text} (repeat with --seed-list {seed_text})",
        cases.len(),
        args.frames
    );
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.jobs.unwrap_or(0))
        .build()
        .context("thread pool")?;
    let started = Instant::now();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let outcomes: Vec<Outcome> = pool.install(|| {
        cases
            .par_iter()
            .map(|c| {
                let o = run_case(c, args.frames)?;
                let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                eprintln!(
                    "[{n}/{}] {} {}x{} {} seed {} stride {}: MAE {:.2} p95 {:.2} km/h, MOTA {:.3} ({:.1} s)",
                    cases.len(),
                    c.scene_name,
                    c.size[0],
                    c.size[1],
                    c.noise.name(),
                    c.seed,
                    c.detect_every,
                    o.report.speed_mae_kmh,
                    o.report.speed_p95_kmh,
                    o.report.mota,
                    o.seconds
                );
                Ok(o)
            })
            .collect::<Result<Vec<_>>>()
    })?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the output folder {}", args.out.display()))?;
    write_runs(&args.out.join("runs.csv"), &outcomes)?;
    write_samples(&args.out.join("samples.csv"), &outcomes)?;
    let (mut md, csv) = table(&outcomes, &seed_text, args.frames);
    if args.detect_every.len() > 1 {
        let (stride_md, stride_csv) = stride_cost(&outcomes);
        md.push('\n');
        md.push_str(&stride_md);
        std::fs::write(args.out.join("stride_cost.csv"), stride_csv)?;
    }
    std::fs::write(args.out.join("accuracy.md"), &md)?;
    std::fs::write(args.out.join("accuracy.csv"), csv)?;
    println!("{md}");
    eprintln!(
        "{} runs in {:.0} s; tables in {}",
        outcomes.len(),
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}

type GroupKey = (String, [u32; 2], Noise, u64);

fn groups(outcomes: &[Outcome]) -> BTreeMap<GroupKey, Vec<&Outcome>> {
    let mut g: BTreeMap<GroupKey, Vec<&Outcome>> = BTreeMap::new();
    for o in outcomes {
        g.entry((
            o.case.scene_name.clone(),
            o.case.size,
            o.case.noise,
            o.case.detect_every,
        ))
        .or_default()
        .push(o);
    }
    // Largest resolution first within a scene.
    g
}

fn table(outcomes: &[Outcome], seeds: &str, frames: u64) -> (String, String) {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Accuracy matrix: {frames} frames per run, seeds {seeds}. Speed over vehicles > 10 km/h \
         (cover: share of their tracked frames with a speed, median over seeds; MAE / p95 km/h: median over seeds, worst seed); heading and position: median over \
         seeds of each run's median; events: precision/recall pooled over seeds (our episodes / \
         scripted); counts: Σ|counted − scripted| / Σ scripted; identity switches summed over \
         seeds.\n"
    );
    md.push_str(
        "| scene | res | noise | stride | speed cover | speed MAE med / worst | speed p95 med / worst | heading ° | \
         position m | MOTA | IDF1 | ID sw (ped) | parked P/R | speeding P/R | risk P/R | counts err |\n",
    );
    md.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    let mut csv = String::from(
        "scene,width,height,noise,detect_every,runs,speed_coverage_median,speed_mae_median,speed_mae_worst,speed_p95_median,\
         speed_p95_worst,heading_median_deg,position_median_m,mota_median,idf1_median,id_switches,\
         id_switches_pedestrian,parked_precision,parked_recall,speeding_precision,speeding_recall,\
         risk_precision,risk_recall,count_abs_error,count_truth\n",
    );
    let mut keys: Vec<_> = groups(outcomes).into_iter().collect();
    keys.sort_by(|a, b| {
        (&a.0.0, std::cmp::Reverse(a.0.1[0]), a.0.2, a.0.3).cmp(&(
            &b.0.0,
            std::cmp::Reverse(b.0.1[0]),
            b.0.2,
            b.0.3,
        ))
    });
    for ((scene, size, noise, stride), runs) in keys {
        let col = |f: &dyn Fn(&DemoReport) -> f64| -> Vec<f64> {
            runs.iter().map(|o| f(&o.report)).collect()
        };
        let mut cover = col(&|r| r.speed_coverage);
        let mut mae = col(&|r| r.speed_mae_kmh);
        let mut p95 = col(&|r| r.speed_p95_kmh);
        let mut heading = col(&|r| r.heading_median_deg);
        let mut position = col(&|r| r.position_median_m);
        let mut mota = col(&|r| r.mota);
        let mut idf1 = col(&|r| r.idf1);
        let switches: u64 = runs.iter().map(|o| o.report.id_switches).sum();
        let ped: u64 = runs
            .iter()
            .map(|o| {
                o.report
                    .id_switches_by_class
                    .get("pedestrian")
                    .copied()
                    .unwrap_or(0)
            })
            .sum();
        let (mut parked, mut speeding, mut risk) =
            (Pooled::default(), Pooled::default(), Pooled::default());
        let (mut count_err, mut count_truth) = (0, 0);
        for o in &runs {
            parked.add(&o.report.parked);
            speeding.add(&o.report.speeding);
            risk.add(&o.report.collision_risk);
            let (e, t) = count_error(&o.report);
            count_err += e;
            count_truth += t;
        }
        let _ = writeln!(
            md,
            "| {scene} | {}x{} | {} | {stride} | {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} | {:.2} | {:.3} | \
             {:.3} | {switches} ({ped}) | {} | {} | {} | {count_err}/{count_truth} |",
            size[0],
            size[1],
            noise.name(),
            median(&mut cover),
            median(&mut mae),
            max(&mae),
            median(&mut p95),
            max(&p95),
            median(&mut heading),
            median(&mut position),
            median(&mut mota),
            median(&mut idf1),
            parked.cell(),
            speeding.cell(),
            risk.cell(),
        );
        let _ = writeln!(
            csv,
            "{scene},{},{},{},{stride},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{switches},{ped},\
             {:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{count_err},{count_truth}",
            size[0],
            size[1],
            noise.name(),
            runs.len(),
            median(&mut cover),
            median(&mut mae),
            max(&mae),
            median(&mut p95),
            max(&p95),
            median(&mut heading),
            median(&mut position),
            median(&mut mota),
            median(&mut idf1),
            parked.precision(),
            parked.recall(),
            speeding.precision(),
            speeding.recall(),
            risk.precision(),
            risk.recall(),
        );
    }
    (md, csv)
}

fn write_runs(path: &std::path::Path, outcomes: &[Outcome]) -> Result<()> {
    let mut s = String::from(
        "scene,width,height,noise,detect_every,seed,seconds,speed_samples,speed_mae,speed_p95,heading_median_deg,\
         position_median_m,calibration_median_m,mota,idf1,id_switches",
    );
    // Every class some scene has, in the reports' order.
    let classes: std::collections::BTreeSet<&str> = outcomes
        .iter()
        .flat_map(|o| o.report.id_switches_by_class.keys().map(String::as_str))
        .collect();
    for c in &classes {
        let _ = write!(s, ",id_switches_{c}");
    }
    s.push_str(
        ",parked_ours,parked_truth,parked_ours_matched,parked_truth_matched,speeding_ours,\
         speeding_truth,speeding_ours_matched,speeding_truth_matched,risk_ours,risk_truth,\
         risk_ours_matched,risk_truth_matched,count_abs_error,count_truth\n",
    );
    for o in outcomes {
        let r = &o.report;
        let c = &o.case;
        let _ = write!(
            s,
            "{},{},{},{},{},{},{:.1},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{}",
            c.scene_name,
            c.size[0],
            c.size[1],
            c.noise.name(),
            c.detect_every,
            c.seed,
            o.seconds,
            r.speed_samples,
            r.speed_mae_kmh,
            r.speed_p95_kmh,
            r.heading_median_deg,
            r.position_median_m,
            r.calibration_median_error_m,
            r.mota,
            r.idf1,
            r.id_switches
        );
        for class in &classes {
            let _ = write!(
                s,
                ",{}",
                r.id_switches_by_class.get(*class).copied().unwrap_or(0)
            );
        }
        for e in [&r.parked, &r.speeding, &r.collision_risk] {
            let _ = write!(
                s,
                ",{},{},{},{}",
                e.ours, e.truth, e.ours_matched, e.truth_matched
            );
        }
        let (e, t) = count_error(r);
        let _ = writeln!(s, ",{e},{t}");
    }
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}

fn write_samples(path: &std::path::Path, outcomes: &[Outcome]) -> Result<()> {
    let mut s = String::from(
        "scene,width,height,noise,detect_every,seed,frame,track,truth,class,truth_kmh,estimate_kmh,sigma_kmh,\
         age_frames,heading_error_deg,truth_x_m,truth_y_m,position_error_m,predicted\n",
    );
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.3}"));
    for o in outcomes {
        let c = &o.case;
        for x in &o.report.samples {
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{},{},{},{:.3},{},{},{},{},{:.3},{:.3},{:.3},{}",
                c.scene_name,
                c.size[0],
                c.size[1],
                c.noise.name(),
                c.detect_every,
                c.seed,
                x.frame,
                x.track_id,
                x.truth_id,
                x.class.name(),
                x.truth_kmh,
                opt(x.estimate_kmh),
                opt(x.sigma_kmh),
                x.track_age_frames,
                opt(x.heading_error_deg),
                x.truth_position_m[0],
                x.truth_position_m[1],
                x.position_error_m,
                u8::from(x.predicted)
            );
        }
    }
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}

/// Each stride's cost against stride 1 of the same scene, resolution, noise and seed: per-seed
/// differences of speed MAE (km/h) and MOTA, median and worst over seeds, and the counting
/// error; one row per scene group and stride, then one per stride over every group.
fn stride_cost(outcomes: &[Outcome]) -> (String, String) {
    let base: BTreeMap<(String, [u32; 2], Noise, u64), &DemoReport> = outcomes
        .iter()
        .filter(|o| o.case.detect_every == 1)
        .map(|o| {
            let c = &o.case;
            ((c.scene_name.clone(), c.size, c.noise, c.seed), &o.report)
        })
        .collect();
    // (group or "all", stride) -> (ΔMAE per seed, ΔMOTA per seed, count error, count truth)
    type Cost = (Vec<f64>, Vec<f64>, u64, u64);
    let mut costs: BTreeMap<(String, u64), Cost> = BTreeMap::new();
    for o in outcomes {
        let c = &o.case;
        let Some(b) = base.get(&(c.scene_name.clone(), c.size, c.noise, c.seed)) else {
            continue;
        };
        let group = format!(
            "{} {}x{} {}",
            c.scene_name,
            c.size[0],
            c.size[1],
            c.noise.name()
        );
        let (e, t) = count_error(&o.report);
        for key in [group, "all".to_string()] {
            let entry = costs.entry((key, c.detect_every)).or_default();
            entry.0.push(o.report.speed_mae_kmh - b.speed_mae_kmh);
            entry.1.push(o.report.mota - b.mota);
            entry.2 += e;
            entry.3 += t;
        }
    }
    let mut md = String::from(
        "Stride cost against stride 1, paired by seed (Δ = stride n − stride 1; MOTA loss is −ΔMOTA):\n\n\
         | group | stride | runs | Δ speed MAE km/h med / worst | Δ MOTA med / worst | counts err |\n\
         |---|---|---|---|---|---|\n",
    );
    let mut csv = String::from(
        "group,detect_every,runs,delta_speed_mae_median,delta_speed_mae_worst,delta_mota_median,\
         delta_mota_worst,count_abs_error,count_truth\n",
    );
    // The pooled rows last.
    let mut rows: Vec<_> = costs.into_iter().collect();
    rows.sort_by(|a, b| ((a.0.0 == "all"), &a.0.0, a.0.1).cmp(&((b.0.0 == "all"), &b.0.0, b.0.1)));
    for ((group, stride), (mut mae, mut mota, err, truth)) in rows {
        let mae_worst = max(&mae);
        let mota_worst = mota
            .iter()
            .copied()
            .filter(|x| x.is_finite())
            .fold(f64::NAN, f64::min);
        let (mae_med, mota_med) = (median(&mut mae), median(&mut mota));
        let _ = writeln!(
            md,
            "| {group} | {stride} | {} | {mae_med:+.2} / {mae_worst:+.2} | {mota_med:+.3} / {mota_worst:+.3} | {err}/{truth} |",
            mae.len()
        );
        let _ = writeln!(
            csv,
            "{group},{stride},{},{mae_med:.4},{mae_worst:.4},{mota_med:.4},{mota_worst:.4},{err},{truth}",
            mae.len()
        );
    }
    (md, csv)
}
