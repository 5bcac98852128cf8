//! Bulk re-fitting: `ehm-gpu fit --batch`. Takes come from a folder, a manifest or an Ego-Exo4D
//! release ([`source`]); a process fits its shard of them ([`shard`]) with one backend, opened
//! once; a reader thread opens the next takes while the current ones are fitted; on the GPU a
//! group of takes is fitted as one engine batch. Every take gets `DIR/<take>/fit.npz` and
//! `fit.json` (written atomically, `fit.json` last, with the fingerprint of what produced it,
//! [`fingerprint`]) and one line in `DIR/summary.jsonl` ([`summary`]). A take whose outputs carry
//! the current fingerprint is skipped, so rerunning a killed batch finishes the rest. A take that
//! fails (an error or a panic) is recorded and the batch goes on.

pub mod fingerprint;
pub mod shard;
pub mod source;
pub mod summary;

use crate::backend::{Backend, CpuBackend};
use crate::error::{Error, Result};
use crate::fit::{init, FitJob, FitOptions, FitProblem, PosePrior};
use crate::geometry::camera::CameraTable;
use crate::model::SmplhModel;
use crate::pipeline;
use crate::quality::QualityOptions;
use crate::take::Take;
use crate::triangulate::{TriOptions, TriOutput};
use serde_json::Value;
use shard::Shard;
use source::{Location, TakeRef};
use std::io::IsTerminal;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Instant, SystemTime, UNIX_EPOCH};
use summary::{Line, Status};

/// Takes read ahead of the fitting.
const READ_AHEAD: usize = 2;
/// Most takes and frames in one GPU engine batch (the engine also keeps to its memory budget).
pub const GROUP_TAKES: usize = 16;
const GROUP_FRAMES: usize = 20_000;

/// What a batch does to each take.
pub struct BatchConfig<'a> {
    /// The output folder.
    pub out_dir: PathBuf,
    /// This process's shard.
    pub shard: Shard,
    /// Stop at the first failure.
    pub fail_fast: bool,
    /// The model.
    pub model: &'a SmplhModel,
    /// The model's file, when it is one (for the fingerprint).
    pub model_file: Option<PathBuf>,
    /// Which detector made the keypoints: with `auto`, each take's own (its take.json, layout or
    /// confidences) picks its defaults ([`crate::confidence::resolve`]) where `explicit` sets
    /// none; a named detector's defaults are already in `tri`, `fit` and `quality`.
    pub detector: crate::confidence::Detector,
    /// Values the user set, which a detector's defaults do not replace.
    pub explicit: crate::confidence::Explicit,
    /// Triangulation options.
    pub tri: TriOptions,
    /// Fit options.
    pub fit: FitOptions,
    /// The pose prior, if any.
    pub prior: Option<PosePrior>,
    /// Quality filter.
    pub quality: QualityOptions,
    /// Every option that changes the result, as JSON (part of the fingerprint).
    pub options: Value,
    /// On a GPU error that is not the take's own (the device lost), go on with the CPU backend.
    pub cpu_fallback: bool,
    /// Most takes in one GPU engine batch ([`GROUP_TAKES`] by default; the CPU fits one take at a
    /// time).
    pub group_takes: usize,
}

/// Counts of a finished batch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BatchReport {
    /// Takes of this shard.
    pub takes: usize,
    /// Fitted.
    pub ok: usize,
    /// Failed.
    pub failed: usize,
    /// Skipped (outputs already there).
    pub skipped: usize,
    /// Frames fitted.
    pub frames: usize,
}

/// Progress of a batch: a bar on a terminal, log lines otherwise.
struct Log {
    bar: Option<indicatif::ProgressBar>,
    total: usize,
    done: usize,
    failed: usize,
    frames: usize,
    start: Instant,
}

impl Log {
    fn new(total: usize) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let pb = indicatif::ProgressBar::new(total as u64);
            pb.set_style(
                indicatif::ProgressStyle::with_template(
                    "{prefix:>8} [{bar:40}] {pos}/{len} takes {msg} (ETA {eta})",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            pb.set_prefix("batch");
            pb
        });
        Log {
            bar,
            total,
            done: 0,
            failed: 0,
            frames: 0,
            start: Instant::now(),
        }
    }

    fn notice(&self, text: &str) {
        match &self.bar {
            Some(b) => b.println(text),
            None => eprintln!("{text}"),
        }
    }

    fn take(&mut self, line: &Line) {
        self.done += 1;
        if line.status == Status::Failed {
            self.failed += 1;
        }
        if line.status == Status::Ok {
            self.frames += line.frames.unwrap_or(0);
        }
        let fps = self.frames as f64 / self.start.elapsed().as_secs_f64().max(1e-9);
        let msg = format!("{fps:.0} frames/s, {} failed", self.failed);
        match &self.bar {
            Some(b) => {
                b.set_message(msg);
                b.inc(1);
                if line.status == Status::Failed {
                    b.println(format!(
                        "failed {}: {}",
                        line.take,
                        line.error.as_deref().unwrap_or("")
                    ));
                }
            }
            None => {
                let what = match line.status {
                    Status::Ok => format!(
                        "ok, {} frames in {:.2} s",
                        line.frames.unwrap_or(0),
                        line.seconds
                    ),
                    Status::Skipped => "skipped (outputs up to date)".to_string(),
                    Status::Failed => format!("failed: {}", line.error.as_deref().unwrap_or("")),
                };
                eprintln!(
                    "[{}/{}] {} {what} ({msg})",
                    self.done, self.total, line.take
                );
            }
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// The message of a caught panic.
fn panic_message(p: Box<dyn std::any::Any + Send>) -> String {
    let text = p
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into());
    format!("internal error (a panic): {text}")
}

/// Runs `f`, turning a panic into an error.
fn guarded<R>(f: impl FnOnce() -> Result<R>) -> Result<R> {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|p| Err(Error::Numerical(panic_message(p))))
}

/// Opens a take of a batch (and picks the wearer).
pub fn open(t: &TakeRef) -> Result<Take> {
    match &t.location {
        Location::Folder(d) => pipeline::open_take(d),
        Location::EgoExo {
            root,
            take,
            keypoints,
        } => pipeline::open_egoexo_take_with(root, take, keypoints, None),
    }
}

/// A take read by the reader thread.
struct Read {
    take: TakeRef,
    result: Result<(Take, CameraTable)>,
    seconds: f64,
}

/// A take that failed before its fit.
struct Failure {
    take: TakeRef,
    error: Error,
    seconds: f64,
    shape: Option<(usize, usize)>,
}

/// A take ready to fit.
struct Ready {
    take: TakeRef,
    data: Take,
    cams: CameraTable,
    tri: TriOutput,
    problem: FitProblem,
    quality: QualityOptions,
    seconds: f64,
    tri_seconds: f64,
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Removes the temporary files a killed process left beside `fit_npz` (only the process fitting
/// a take writes in its folder).
fn remove_stale_temporaries(fit_npz: &std::path::Path) {
    let Some(dir) = fit_npz.parent() else { return };
    let mine = format!(".{}.tmp", std::process::id());
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if (n.starts_with(".fit.npz.") || n.starts_with(".fit.json."))
            && n.ends_with(".tmp")
            && !n.ends_with(&mine)
        {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

fn check_name(name: &str) -> Result<()> {
    if name.is_empty() || name == "." || name == ".." || name.contains(['/', '\\']) {
        return Err(Error::usage(format!(
            "take name {name:?} cannot name an output folder"
        )));
    }
    Ok(())
}

struct Runner<'a> {
    cfg: &'a BatchConfig<'a>,
    backend: Box<dyn Backend>,
    log: Log,
    report: BatchReport,
    stop: &'a AtomicBool,
}

impl Runner<'_> {
    fn fit_path(&self, name: &str) -> PathBuf {
        self.cfg.out_dir.join(name).join("fit.npz")
    }

    fn fingerprint(&self, t: &TakeRef) -> Result<Value> {
        fingerprint::fingerprint(
            fingerprint::files(&t.inputs())?,
            &self.cfg.model.source,
            self.cfg.model_file.as_deref(),
            &self.backend.name(),
            self.cfg.options.clone(),
        )
    }

    fn record(&mut self, line: Line) -> Result<()> {
        match line.status {
            Status::Ok => {
                self.report.ok += 1;
                self.report.frames += line.frames.unwrap_or(0);
            }
            Status::Failed => self.report.failed += 1,
            Status::Skipped => self.report.skipped += 1,
        }
        if line.status == Status::Failed && self.cfg.fail_fast {
            self.stop.store(true, Ordering::SeqCst);
        }
        self.log.take(&line);
        summary::append(&self.cfg.out_dir, &line)
    }

    fn line(&self, take: &str, status: Status) -> Line {
        Line {
            take: take.to_string(),
            status,
            error: None,
            frames: None,
            views: None,
            seconds: 0.0,
            backend: self.backend.name(),
            quality_passed: None,
            mpjpe_body_mm: None,
            mpjpe_hands_mm: None,
            shard: self.cfg.shard.to_string(),
            time: now(),
        }
    }

    fn failed(
        &mut self,
        take: &str,
        e: &Error,
        seconds: f64,
        shape: Option<(usize, usize)>,
    ) -> Result<()> {
        let mut l = self.line(take, Status::Failed);
        l.error = Some(e.to_string());
        l.seconds = seconds;
        l.frames = shape.map(|s| s.0);
        l.views = shape.map(|s| s.1);
        self.record(l)
    }

    /// A take's own options: with `--detector auto` the defaults its detector calls for
    /// (where the user set none), and the hip adjustment its keypoint layout needs, as a single
    /// `fit` of it would use.
    fn take_options(&self, data: &Take) -> (TriOptions, FitOptions, QualityOptions) {
        let (mut tri, mut fit, mut quality) = (
            self.cfg.tri.clone(),
            self.cfg.fit.clone(),
            self.cfg.quality.clone(),
        );
        if self.cfg.detector == crate::confidence::Detector::Auto {
            let (_, th, _) = crate::confidence::resolve(self.cfg.detector, data);
            self.cfg
                .explicit
                .apply(&th, &mut tri, &mut fit, &mut quality);
        }
        (tri, pipeline::options_for_take(&fit, data).0, quality)
    }

    /// Triangulates a take with the current backend and poses its fitting problem; its quality
    /// filter and the seconds the triangulation took.
    fn triangulate(
        &self,
        data: &Take,
        cams: &CameraTable,
    ) -> Result<(TriOutput, FitProblem, QualityOptions, f64)> {
        let (tri_opts, fit_opts, quality) = self.take_options(data);
        let t0 = Instant::now();
        let tri = pipeline::triangulate_take(
            self.backend.as_ref(),
            data,
            cams,
            &tri_opts,
            &crate::progress::Progress::hidden(),
        )?;
        let tri_seconds = t0.elapsed().as_secs_f64();
        let problem = FitProblem::new(
            self.cfg.model,
            &pipeline::fit_data(data, cams, &tri),
            &fit_opts,
            self.cfg.prior.clone(),
        )?;
        Ok((tri, problem, quality, tri_seconds))
    }

    fn prepare(&self, r: Read) -> std::result::Result<Ready, Box<Failure>> {
        let (data, cams) = match r.result {
            Ok(x) => x,
            Err(error) => {
                return Err(Box::new(Failure {
                    take: r.take,
                    error,
                    seconds: r.seconds,
                    shape: None,
                }))
            }
        };
        let shape = Some((data.frames, data.views.len()));
        let t0 = Instant::now();
        let res = guarded(|| self.triangulate(&data, &cams));
        let seconds = r.seconds + t0.elapsed().as_secs_f64();
        match res {
            Ok((tri, problem, quality, tri_seconds)) => Ok(Ready {
                take: r.take,
                data,
                cams,
                tri,
                problem,
                quality,
                seconds,
                tri_seconds,
            }),
            Err(error) => Err(Box::new(Failure {
                take: r.take,
                error,
                seconds,
                shape,
            })),
        }
    }

    /// Fits a group of takes (one engine batch) and writes their outputs.
    fn fit_group(&mut self, group: Vec<Ready>) -> Result<()> {
        if group.is_empty() {
            return Ok(());
        }
        let t0 = Instant::now();
        let starts: Vec<Result<crate::fit::FitState>> = group
            .iter()
            .map(|g| guarded(|| init::initial_state(&g.problem)))
            .collect();
        let mut ready = Vec::new();
        for (g, s) in group.into_iter().zip(starts) {
            match s {
                Ok(s) => ready.push((g, s)),
                Err(e) => {
                    let shape = Some((g.data.frames, g.data.views.len()));
                    self.failed(&g.take.name, &e, g.seconds, shape)?;
                }
            }
        }
        if ready.is_empty() {
            return Ok(());
        }
        let fits = loop {
            let jobs: Vec<FitJob> = ready
                .iter()
                .map(|(g, s)| FitJob {
                    problem: &g.problem,
                    start: s.clone(),
                })
                .collect();
            let res = guarded(|| {
                self.backend
                    .fit_batch(&jobs, &crate::progress::Progress::hidden())
            });
            match res {
                Ok(b) => break b.fits,
                Err(e) if self.cfg.cpu_fallback && self.backend.is_gpu() => {
                    self.log.notice(&format!(
                        "notice: the GPU failed ({e}); the remaining takes go to the CPU backend"
                    ));
                    self.backend = Box::new(CpuBackend::new());
                    // This group was triangulated on the GPU: again on the CPU, so that every
                    // take from here on is a CPU take throughout.
                    let mut again = Vec::with_capacity(ready.len());
                    for (mut g, _) in ready {
                        let redo = guarded(|| {
                            let (tri, problem, _, _) = self.triangulate(&g.data, &g.cams)?;
                            let start = init::initial_state(&problem)?;
                            Ok((tri, problem, start))
                        });
                        match redo {
                            Ok((tri, problem, start)) => {
                                g.tri = tri;
                                g.problem = problem;
                                again.push((g, start));
                            }
                            Err(e) => {
                                let shape = Some((g.data.frames, g.data.views.len()));
                                self.failed(&g.take.name, &e, g.seconds, shape)?;
                            }
                        }
                    }
                    ready = again;
                    if ready.is_empty() {
                        return Ok(());
                    }
                }
                Err(e) => {
                    let msg = e.to_string();
                    break ready.iter().map(|_| Err(Error::Gpu(msg.clone()))).collect();
                }
            }
        };
        let group_seconds = t0.elapsed().as_secs_f64();
        let total_frames: usize = ready.iter().map(|(g, _)| g.data.frames).sum();
        for ((g, _), fit) in ready.into_iter().zip(fits) {
            let share = group_seconds * g.data.frames as f64 / total_frames.max(1) as f64;
            let t1 = Instant::now();
            let shape = Some((g.data.frames, g.data.views.len()));
            let res = guarded(|| {
                let outcome = fit?;
                self.finish(&g, outcome, share)
            });
            let seconds = g.seconds + share + t1.elapsed().as_secs_f64();
            match res {
                Ok(mut l) => {
                    l.seconds = seconds;
                    self.record(l)?;
                }
                Err(e) => self.failed(&g.take.name, &e, seconds, shape)?,
            }
        }
        Ok(())
    }

    /// Quality filter, evaluation and outputs of one fitted take; its summary line.
    fn finish(&self, g: &Ready, outcome: crate::fit::FitOutcome, fit_seconds: f64) -> Result<Line> {
        let b = self.backend.as_ref();
        let run = pipeline::finish_fit(
            b,
            self.cfg.model,
            &g.data,
            &g.cams,
            &g.tri,
            &g.quality,
            outcome,
        )?;
        let fp = self.fingerprint(&g.take)?;
        let path = self.fit_path(&g.take.name);
        remove_stale_temporaries(&path);
        pipeline::write_fit(
            &path,
            &g.data,
            &run,
            &g.cams,
            &g.tri,
            &pipeline::FitRecord {
                backend: &b.name(),
                model: &self.cfg.model.source,
                opts: &g.problem.opts,
                seconds: (g.tri_seconds, fit_seconds),
                fingerprint: Some(fp),
            },
        )?;
        let mut l = self.line(&g.take.name, Status::Ok);
        l.frames = Some(g.data.frames);
        l.views = Some(g.data.views.len());
        l.quality_passed = Some(run.quality.passed);
        if let Some(gt) = pipeline::gt_keypoints(&g.data, 3) {
            let r = crate::eval::evaluate_keypoints(run.keypoints.view(), gt.view())?;
            l.mpjpe_body_mm = r.body.and_then(|p| p.mpjpe.mean_mm);
            l.mpjpe_hands_mm = r.hands.and_then(|p| p.mpjpe.mean_mm);
        }
        Ok(l)
    }
}

/// Fits the takes of `cfg.shard` among `takes` with `backend`; see the module docs.
pub fn run(backend: Box<dyn Backend>, takes: &[TakeRef], cfg: &BatchConfig) -> Result<BatchReport> {
    std::fs::create_dir_all(&cfg.out_dir).map_err(|e| Error::io(&cfg.out_dir, e))?;
    let mine: Vec<&TakeRef> = takes.iter().filter(|t| cfg.shard.owns(&t.name)).collect();
    let stop = AtomicBool::new(false);
    let mut r = Runner {
        cfg,
        backend,
        log: Log::new(mine.len()),
        report: BatchReport {
            takes: mine.len(),
            ..Default::default()
        },
        stop: &stop,
    };
    // Skips and bad names first; the rest are read ahead and fitted.
    let mut todo: Vec<TakeRef> = Vec::new();
    for t in mine {
        if let Err(e) = check_name(&t.name) {
            r.failed(&t.name, &e, 0.0, None)?;
            continue;
        }
        let fp = match r.fingerprint(t) {
            Ok(fp) => fp,
            Err(e) => {
                r.failed(&t.name, &e, 0.0, None)?;
                continue;
            }
        };
        let path = r.fit_path(&t.name);
        if let Some(meta) = fingerprint::finished_with(&path, &fp) {
            let mut l = r.line(&t.name, Status::Skipped);
            l.frames = meta["frames"].as_u64().map(|v| v as usize);
            l.views = meta["views"].as_u64().map(|v| v as usize);
            l.quality_passed = meta["quality"]["passed"].as_bool();
            r.record(l)?;
        } else {
            todo.push(t.clone());
        }
    }
    let group_takes = if r.backend.is_gpu() {
        cfg.group_takes.max(1)
    } else {
        1
    };
    let stop = &stop;
    let result = std::thread::scope(|s| -> Result<()> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Read>(READ_AHEAD);
        s.spawn(move || {
            for t in todo {
                if stop.load(Ordering::SeqCst) {
                    break;
                }
                let t0 = Instant::now();
                let result = guarded(|| {
                    let take = open(&t)?;
                    let cams = pipeline::camera_table(&take);
                    Ok((take, cams))
                });
                let read = Read {
                    take: t,
                    result,
                    seconds: t0.elapsed().as_secs_f64(),
                };
                if tx.send(read).is_err() {
                    break;
                }
            }
        });
        let mut group: Vec<Ready> = Vec::new();
        let mut frames = 0;
        for read in rx.iter() {
            if r.stop.load(Ordering::SeqCst) {
                break;
            }
            match r.prepare(read) {
                Ok(g) => {
                    frames += g.data.frames;
                    group.push(g);
                }
                Err(f) => r.failed(&f.take.name, &f.error, f.seconds, f.shape)?,
            }
            if group.len() >= group_takes || frames >= GROUP_FRAMES {
                r.fit_group(std::mem::take(&mut group))?;
                frames = 0;
            }
        }
        if !r.stop.load(Ordering::SeqCst) {
            r.fit_group(group)?;
        }
        Ok(())
    });
    r.log.finish();
    result?;
    Ok(r.report)
}
