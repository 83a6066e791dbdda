//! What the `isomill-sim` binary does: serve on a pty until a signal or idle timeout, or
//! verify a cut against a target. `main.rs` only parses arguments.

use std::path::PathBuf;
use std::time::Duration;

use nix::sys::signal::{SigSet, Signal};
use nix::sys::signalfd::{SfdFlags, SignalFd};

use crate::faults::{FaultParseError, FaultSpec};
use crate::machine::MachineConfig;
use crate::options::{BuildOptions, BuildOptionsError};
use crate::pins::{Pins, PinsParseError};
use crate::server::{Sim, SimConfig, SimError};
use crate::settings::{Settings, SettingsFileError};
use crate::stock::{HeightField, HeightFieldIoError, StockBox};
use crate::tool::{Tool, ToolParseError};
use crate::verify::{compare, write_deviation_png, VerifyError};

/// Largest height field the binary accepts (4 bytes a cell: 1.6 GB).
pub const MAX_CELLS: u64 = 400_000_000;

/// Options of the serve mode (strings as given on the command line).
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub link: PathBuf,
    pub baud: u32,
    pub time_scale: f64,
    pub tool: String,
    pub stock: Option<String>,
    pub cell: f64,
    pub cut_out: Option<PathBuf>,
    pub faults: Option<String>,
    pub settings: Option<PathBuf>,
    pub exit_when_idle: Option<f64>,
    /// `$I` option letters (`V` when not given).
    pub options: Option<String>,
    /// Switches closed (the door: open) at power-up.
    pub pins: Option<String>,
    /// Per-line processing time, ms (None: the default for the clock).
    pub block_time_ms: Option<f64>,
}

/// Errors of the binary, each naming what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    #[error("--tool: {0}")]
    Tool(#[from] ToolParseError),
    #[error("--stock: {0}")]
    Stock(#[from] isomill_protocol::AabbError),
    #[error("--faults: {0}")]
    Faults(#[from] FaultParseError),
    #[error("--settings: {0}")]
    Settings(#[from] SettingsFileError),
    #[error("--cell must be a positive number of mm, got {0}")]
    Cell(f64),
    #[error("--stock/--cell: {nx}×{ny} cells is more than the {max} this sim allows (use a larger --cell)")]
    TooManyCells { nx: u64, ny: u64, max: u64 },
    #[error("--time-scale must be ≥ 0, got {0}")]
    TimeScale(f64),
    #[error("signals: {0}")]
    Signal(#[from] nix::Error),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    HeightField(#[from] HeightFieldIoError),
    #[error(transparent)]
    Verify(#[from] VerifyError),
    #[error("--tolerance must be ≥ 0, got {0}")]
    Tolerance(f64),
    #[error("--options: {0}")]
    Options(#[from] BuildOptionsError),
    #[error("--pins: {0}")]
    Pins(#[from] PinsParseError),
    #[error("--block-time must be a number of ms ≥ 0, got {0}")]
    BlockTime(f64),
}

/// Build the sim's configuration from command-line options.
pub fn sim_config(o: &ServeOptions) -> Result<SimConfig, AppError> {
    if !(o.cell > 0.0 && o.cell.is_finite()) {
        return Err(AppError::Cell(o.cell));
    }
    if !(o.time_scale >= 0.0 && o.time_scale.is_finite()) {
        return Err(AppError::TimeScale(o.time_scale));
    }
    let mut settings = Settings::default();
    if let Some(p) = &o.settings {
        settings.load_file(p)?;
    }
    if let Some(ms) = o.block_time_ms {
        if !(ms >= 0.0 && ms.is_finite()) {
            return Err(AppError::BlockTime(ms));
        }
    }
    let stock = o.stock.as_deref().map(str::parse::<StockBox>).transpose()?;
    if let Some(b) = &stock {
        let nx = ((b.max[0] - b.min[0]) / o.cell).ceil() as u64;
        let ny = ((b.max[1] - b.min[1]) / o.cell).ceil() as u64;
        if nx.saturating_mul(ny) > MAX_CELLS {
            return Err(AppError::TooManyCells {
                nx,
                ny,
                max: MAX_CELLS,
            });
        }
    }
    let machine = MachineConfig {
        settings,
        tool: o.tool.parse::<Tool>()?,
        stock,
        cell: o.cell,
        faults: match &o.faults {
            Some(s) => s.parse::<FaultSpec>()?,
            None => FaultSpec::default(),
        },
        options: match &o.options {
            Some(s) => s.parse::<BuildOptions>()?,
            None => BuildOptions::default(),
        },
        pins: match &o.pins {
            Some(s) => s.parse::<Pins>()?,
            None => Pins::default(),
        },
        block_time: o.block_time_ms.map(|ms| ms / 1000.0),
    };
    Ok(SimConfig {
        link: o.link.clone(),
        baud: o.baud,
        time_scale: o.time_scale,
        machine,
        cut_out: o.cut_out.clone(),
        exit_when_idle: o.exit_when_idle,
    })
}

/// Serve until SIGINT/SIGTERM or the idle timeout; then write the cut and report.
pub fn serve(o: &ServeOptions) -> Result<(), AppError> {
    let cfg = sim_config(o)?;
    // Block the signals before any thread exists, so every thread inherits the mask and
    // they can only arrive through the signalfd.
    let mut mask = SigSet::empty();
    mask.add(Signal::SIGINT);
    mask.add(Signal::SIGTERM);
    mask.thread_block()?;
    let mut sfd = SignalFd::with_flags(&mask, SfdFlags::SFD_NONBLOCK)?;
    let (handle, pts) = Sim::spawn(cfg)?;
    println!("isomill-sim: {} -> {}", o.link.display(), pts.display());
    loop {
        if sfd.read_signal()?.is_some() || handle.finished() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let stats = handle.stats();
    let dropped = handle.rx_dropped();
    let lines = handle.lines_received();
    handle.stop()?;
    println!("isomill-sim: {lines} lines received, {dropped} bytes lost to RX overflow");
    if let Some(s) = stats {
        println!(
            "isomill-sim: removed {:.3} mm³, {} rapid crash(es){}",
            s.removed_volume,
            s.crashes,
            s.first_crash
                .map(|c| format!(
                    ", first at X{:.3} Y{:.3} Z{:.3} (t={:.3}s)",
                    c.at[0], c.at[1], c.at[2], c.time
                ))
                .unwrap_or_default()
        );
        if let Some(p) = &o.cut_out {
            println!("isomill-sim: cut surface written to {}", p.display());
        }
    }
    Ok(())
}

/// `verify CUT TARGET`: print the comparison (text or JSON), optionally write the PNG.
/// The target is sampled at the cut's cell centres (nearest target cell), so the grids
/// need not coincide.
pub fn verify(
    cut: &std::path::Path,
    target: &std::path::Path,
    tolerance: f64,
    png: Option<&std::path::Path>,
    json: bool,
    placement: Option<[f64; 4]>,
) -> Result<String, AppError> {
    if !(tolerance >= 0.0 && tolerance.is_finite()) {
        return Err(AppError::Tolerance(tolerance));
    }
    let c = HeightField::read_exr(cut)?;
    let (report, dev) = match HeightField::read_exr(target) {
        Ok(t) => compare(&c, &t, tolerance),
        Err(e) => {
            if !crate::verify::PlacedDepthMap::is_depth_map(target) {
                return Err(e.into());
            }
            let Some(p) = placement else {
                return Err(crate::verify::VerifyError::NeedsPlacement {
                    path: target.display().to_string(),
                }
                .into());
            };
            let t = crate::verify::PlacedDepthMap::read(target, p)?;
            compare(&c, &t, tolerance)
        }
    };
    if let Some(p) = png {
        write_deviation_png(p, &dev, c.nx, c.ny, &report)?;
    }
    Ok(if json {
        serde_json::to_string_pretty(&report).unwrap_or_default()
    } else {
        format!(
            "cells compared      {}\nmax gouge           {:.4} mm{}\nexcess mean         {:.4} mm\nexcess p95          {:.4} mm\nexcess max          {:.4} mm\nout of tolerance    {:.3} mm² (|dev| > {} mm)\ngouged beyond tol.  {:.3} mm²",
            report.cells_compared,
            report.max_gouge,
            report
                .max_gouge_at
                .map(|a| format!(" at X{:.3} Y{:.3}", a[0], a[1]))
                .unwrap_or_default(),
            report.excess_mean,
            report.excess_p95,
            report.excess_max,
            report.area_out_of_tolerance,
            report.tolerance,
            report.area_gouged
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> ServeOptions {
        ServeOptions {
            link: PathBuf::from("/tmp/mill"),
            baud: 115_200,
            time_scale: 1.0,
            tool: "ball:6".into(),
            stock: None,
            cell: 0.05,
            cut_out: None,
            faults: None,
            settings: None,
            exit_when_idle: None,
            options: None,
            pins: None,
            block_time_ms: None,
        }
    }

    #[test]
    fn options_pins_and_block_time_reach_the_machine_config() {
        let c = sim_config(&opts()).unwrap();
        assert_eq!(c.machine.options, BuildOptions::default());
        assert_eq!(c.machine.pins, Pins::default());
        assert_eq!(c.machine.block_time, None);
        let mut o = opts();
        o.options = Some("MV+".into());
        o.pins = Some("X,door".into());
        o.block_time_ms = Some(5.0);
        let c = sim_config(&o).unwrap();
        assert_eq!(c.machine.options.letters(), "VM+");
        assert!(c.machine.pins.limit[0] && c.machine.pins.door_open);
        assert_eq!(c.machine.block_time, Some(0.005));
    }

    #[test]
    fn bad_options_pins_and_block_time_name_the_flag() {
        let mut o = opts();
        o.options = Some("VQ".into());
        let e = sim_config(&o).unwrap_err().to_string();
        assert!(e.starts_with("--options:") && e.contains("'Q'"), "{e}");
        let mut o = opts();
        o.pins = Some("X,W".into());
        let e = sim_config(&o).unwrap_err().to_string();
        assert!(e.starts_with("--pins:") && e.contains("\"W\""), "{e}");
        let mut o = opts();
        o.block_time_ms = Some(-1.0);
        let e = sim_config(&o).unwrap_err().to_string();
        assert!(e.starts_with("--block-time"), "{e}");
    }
}
