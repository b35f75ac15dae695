//! Command-line parsing and dispatch. Add a subcommand by adding a module with an `Args` struct
//! and a `run` function, and a variant to [`Command`].

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod calibrate;
#[cfg(feature = "demo")]
mod demo;
#[cfg(feature = "onnx")]
mod detect;
mod eval;
#[cfg(feature = "fleet")]
mod fleet;
mod run;
#[cfg(feature = "serve")]
mod serve;
mod track;

/// Traffic-Net: video from a fixed traffic camera in, metric traffic information out.
#[derive(Debug, Parser)]
#[command(name = "traffic-net", version, about)]
struct Cli {
    /// More log output (-v: info, -vv: debug); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Detect road users in images with an ONNX (YOLOX / YOLOv5 / YOLOv8-11) model.
    #[cfg(feature = "onnx")]
    Detect(detect::DetectArgs),
    /// A synthetic scene through the whole pipeline (no model, no download), with its errors
    /// against the exact ground truth.
    #[cfg(feature = "demo")]
    Demo(demo::DemoArgs),
    /// Video + calibration (+ model) → annotated video, BEV video, tracks, events, heat maps, report.
    Run(run::RunArgs),
    /// The pipeline live: a control-room page, MJPEG streams, server-sent events, counts,
    /// heat maps and metrics over HTTP (files optional).
    #[cfg(feature = "serve")]
    Serve(serve::ServeArgs),
    /// Many cameras on NATS JetStream: workers, cameras, an aggregator of their counts.
    #[cfg(feature = "fleet")]
    Fleet(fleet::FleetArgs),
    /// Calibrate a camera against a satellite image (automatic SG-IPM, or hand-picked points).
    Calibrate(calibrate::CalibrateArgs),
    /// MOTChallenge det.txt → MOTChallenge tracks (MOMCT, or --sort for the SORT configuration).
    Track(track::TrackArgs),
    /// MOT metrics (MOTA, IDF1, ...) of a result against ground truth.
    Eval(eval::EvalArgs),
}

/// Parses the arguments, runs the subcommand, and turns an error into a message and exit code 1.
pub fn main() -> ExitCode {
    ignore_file_size_signal();
    let cli = Cli::parse();
    let level = match cli.verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(level))
        .format_timestamp(None)
        .init();
    let result = match cli.command {
        #[cfg(feature = "onnx")]
        Command::Detect(args) => detect::run(args),
        #[cfg(feature = "demo")]
        Command::Demo(args) => demo::run(args),
        Command::Run(args) => run::run(args),
        #[cfg(feature = "serve")]
        Command::Serve(args) => serve::run(args),
        #[cfg(feature = "fleet")]
        Command::Fleet(args) => fleet::run(args),
        Command::Calibrate(args) => calibrate::run(args),
        Command::Track(args) => track::run(args),
        Command::Eval(args) => eval::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.is::<Interrupted>() => {
            eprintln!("traffic-net: {e}");
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("traffic-net: error: {}", error_chain(&e));
            ExitCode::FAILURE
        }
    }
}

/// Reads an image given on the command line (`what` names it in messages: "satellite image",
/// "road mask"): too large or unreadable is an error naming the file, a damaged (cut-short)
/// one a warning.
pub(crate) fn open_image(path: &std::path::Path, what: &str) -> anyhow::Result<image::RgbImage> {
    let (image, damage) = traffic_net::video::read_image(path).map_err(|e| match e {
        traffic_net::video::VideoError::BadImage { reason, .. } => {
            anyhow::anyhow!("{what} {}: {reason}", path.display())
        }
        other => anyhow::Error::new(other).context(format!("{what} {}", path.display())),
    })?;
    if let Some(damage) = damage {
        eprintln!("traffic-net: warning: {what} {}: {damage}", path.display());
    }
    Ok(image)
}

/// A write past the file-size limit (`ulimit -f`) kills the process with SIGXFSZ by default,
/// leaving partial files and no message. Ignored, the write fails with EFBIG instead, which
/// the outputs report by file name and clean up after (ffmpeg children inherit it too).
fn ignore_file_size_signal() {
    #[cfg(unix)]
    // SAFETY: setting a signal's disposition to SIG_IGN at start-up, before any thread exists,
    // touches no Rust state.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
}

/// A run stopped by Ctrl-C / SIGTERM after finalising its outputs: exit 130, the shell's
/// convention for "ended by an interrupt", so a script does not take it for a complete run.
#[derive(Debug, thiserror::Error)]
pub enum Interrupted {
    /// The outputs were finished with what was processed.
    #[error("interrupted: the outputs cover the {frames} frames processed until then")]
    Finalised {
        /// Frames processed.
        frames: u64,
    },
    /// Nothing was written (a result that is whole or not at all).
    #[error("interrupted: nothing written")]
    NothingWritten,
}

/// The error and its causes joined by `: `, each cause left out when the message before already
/// shows it (a library error that shows its source, wrapped by context, would otherwise print
/// `Is a directory (os error 21): Is a directory (os error 21)`).
fn error_chain(error: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in error.chain() {
        let part = cause.to_string();
        if text.contains(&part) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&part);
    }
    text
}

#[cfg(test)]
mod tests {
    use super::error_chain;

    #[test]
    fn a_cause_shown_by_its_error_is_not_repeated() {
        let io = std::io::Error::new(
            std::io::ErrorKind::IsADirectory,
            "Is a directory (os error 21)",
        );
        #[derive(Debug, thiserror::Error)]
        #[error("renaming into place {path}: {source}")]
        struct Shows {
            path: String,
            source: std::io::Error,
        }
        let e = anyhow::Error::new(Shows {
            path: "folder".into(),
            source: io,
        })
        .context("writing folder");
        assert_eq!(
            error_chain(&e),
            "writing folder: renaming into place folder: Is a directory (os error 21)"
        );
        // Shown in the middle of the message, as `OutputError::Folder` does.
        let folder = anyhow::Error::new(std::io::Error::other("Not a directory (os error 20)"))
            .context("output folder /dev/null/x: not writable (Not a directory (os error 20)); choose another --out folder");
        assert_eq!(error_chain(&folder).matches("os error 20").count(), 1);
        let plain = anyhow::anyhow!("inner").context("outer");
        assert_eq!(error_chain(&plain), "outer: inner");
    }
}
