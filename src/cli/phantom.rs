//! `isomill phantom`: write a built-in phantom as NRRD (int16, gzip).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;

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
    #[arg(long, value_name = "X,Y,Z", default_value = "1,1,1", allow_hyphen_values = true,
          value_parser = super::args::spacing)]
    pub spacing: [f64; 3],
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

pub fn run(args: PhantomArgs) -> anyhow::Result<()> {
    super::args::check_output("--out", &args.out, &["nrrd", "nhdr"], "an NRRD volume")?;
    let spec = PhantomSpec {
        kind: args.name,
        spacing: args.spacing,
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
    fn spacing_errors_name_the_flag() {
        use crate::cli::Cli;
        use clap::Parser;
        for bad in ["1,1", "1,x,1", "1,0,1", "1,-2,1", "1,1,inf", "1,2,3,4"] {
            let e = Cli::try_parse_from([
                "isomill",
                "phantom",
                "sphere",
                "--out",
                "p.nrrd",
                "--spacing",
                bad,
            ])
            .unwrap_err()
            .to_string();
            assert!(e.contains("--spacing") && e.contains(bad), "{bad}: {e}");
        }
    }

    #[test]
    fn kind_names_round_trip() {
        for k in [PhantomKind::Sphere, PhantomKind::Plates, PhantomKind::Skull] {
            assert_eq!(k.to_string().parse::<PhantomKind>().unwrap(), k);
        }
        assert!("cube".parse::<PhantomKind>().unwrap_err().contains("cube"));
    }
}
