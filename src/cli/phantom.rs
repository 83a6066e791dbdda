//! `isomill phantom`: write a built-in phantom as NRRD (int16, gzip).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};

use crate::volume::nrrd::{self, WriteOptions};
use crate::volume::phantom::{try_build, PhantomError, PhantomKind, PhantomSpec};

#[derive(Debug, clap::Args)]
pub struct PhantomArgs {
    /// Which phantom: sphere, plates or skull.
    pub name: PhantomKind,
    /// Output file (.nrrd, or .nhdr for a detached header).
    #[arg(long)]
    pub out: PathBuf,
    /// Voxel spacing in mm: `X,Y,Z`, or one value for all three axes.
    #[arg(long, default_value = "1,1,1", allow_negative_numbers = true)]
    pub spacing: String,
    /// Standard deviation of added Gaussian noise, HU.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub noise: f64,
    /// Standard deviation of the Gaussian blur (scanner PSF), mm.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub blur: f64,
    /// Seed of the noise generator.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Parses `X,Y,Z` (or a single value) into a spacing, naming the flag in every error.
pub fn parse_spacing(s: &str) -> anyhow::Result<[f64; 3]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let values = parts
        .iter()
        .enumerate()
        .map(|(n, p)| {
            let v: f64 = p.parse().with_context(|| {
                format!("--spacing `{s}`: value {} (`{p}`) is not a number", n + 1)
            })?;
            if !(v.is_finite() && v > 0.0) {
                bail!(
                    "--spacing `{s}`: value {} is {v}: it must be a positive number of mm",
                    n + 1
                );
            }
            Ok(v)
        })
        .collect::<anyhow::Result<Vec<f64>>>()?;
    match values[..] {
        [v] => Ok([v; 3]),
        [x, y, z] => Ok([x, y, z]),
        _ => bail!(
            "--spacing `{s}`: expected X,Y,Z (three values) or one value, got {}",
            values.len()
        ),
    }
}

pub fn run(args: PhantomArgs) -> anyhow::Result<()> {
    let spacing = parse_spacing(&args.spacing)?;
    let ext = args
        .out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    if !matches!(ext.as_deref(), Some("nrrd" | "nhdr")) {
        bail!(
            "--out {}: the phantom is written as NRRD, so the name must end in .nrrd or .nhdr",
            args.out.display()
        );
    }
    let spec = PhantomSpec {
        kind: args.name,
        spacing,
        noise_hu: args.noise,
        blur_mm: args.blur,
        seed: args.seed,
    };
    let start = Instant::now();
    let phantom = try_build(&spec).map_err(|e| {
        let flag = match e {
            PhantomError::BadSpacing { .. } | PhantomError::TooLarge { .. } => "--spacing",
            PhantomError::BadNoise(_) => "--noise",
            PhantomError::BadBlur(_) => "--blur",
        };
        anyhow::anyhow!("phantom {}: {flag}: {e}", spec.kind)
    })?;
    let built = start.elapsed().as_secs_f64();
    nrrd::write(&args.out, &phantom.volume, WriteOptions::default())
        .with_context(|| format!("writing phantom {}", spec.kind))?;
    let [nx, ny, nz] = phantom.volume.dims();
    let [sx, sy, sz] = phantom.volume.spacing();
    outln!(
        "phantom {}: {nx}×{ny}×{nz} voxels, spacing {sx}×{sy}×{sz} mm, iso {} HU, built in {built:.2} s, total {:.2} s → {}",
        spec.kind,
        phantom.iso,
        start.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spacing_forms() {
        assert_eq!(parse_spacing("1,1,2.3").unwrap(), [1.0, 1.0, 2.3]);
        assert_eq!(parse_spacing(" 0.5 , 0.5,1 ").unwrap(), [0.5, 0.5, 1.0]);
        assert_eq!(parse_spacing("0.7").unwrap(), [0.7; 3]);
    }

    #[test]
    fn spacing_errors_name_the_flag() {
        for bad in ["1,1", "1,x,1", "1,0,1", "1,-2,1", "1,1,inf", "", "1,2,3,4"] {
            let e = format!("{:#}", parse_spacing(bad).unwrap_err());
            assert!(e.contains("--spacing"), "{bad}: {e}");
        }
        let e = format!("{:#}", parse_spacing("1,x,1").unwrap_err());
        assert!(e.contains("value 2"), "{e}");
    }

    #[test]
    fn kind_names_round_trip() {
        for k in [PhantomKind::Sphere, PhantomKind::Plates, PhantomKind::Skull] {
            assert_eq!(k.to_string().parse::<PhantomKind>().unwrap(), k);
        }
        assert!("cube".parse::<PhantomKind>().unwrap_err().contains("cube"));
    }
}
