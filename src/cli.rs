//! Flags and value parsers shared by the training-side tools, so each flag is defined (and documented in
//! `--help`) once: [`RunFlags`] for every tool that runs training (`avdc-train`, `avdc-finetune`,
//! `avdc-ablate`), [`DeviceFlag`] and [`SetFlags`] for the tools that only load a model (`avdc-eval`,
//! `avdc-sample`).

use std::time::Duration;

use burn::tensor::Device;

/// Exit-code paragraph of the tools that only load a model (`avdc-eval`, `avdc-sample`).
pub const LOAD_HELP: &str = "Exit codes: 0 done; 1 error; 2 usage.";

/// Exit-code paragraph of the training tools.
pub const HELP: &str = "Exit codes: 0 done (also: stopped by --max-steps, --time-budget or SIGTERM/SIGINT after \
writing a checkpoint, or the run was already finished); 1 error; 2 usage; 3 the run is locked by another process.";

/// `--device`.
#[derive(Debug, Clone, clap::Args)]
pub struct DeviceFlag {
    /// Backend: cpu (alias flex: burn's flex CPU backend, the default), vulkan[:N], wgpu[:N] or cuda[:N] (the
    /// N-th GPU); the GPU ones need the cargo feature of the same name.
    #[arg(long, default_value = "cpu", value_parser = DeviceParser)]
    pub device: String,
}

impl DeviceFlag {
    /// The device, opened (the name was checked when the arguments were parsed), and what it is; logged.
    pub fn open(&self) -> anyhow::Result<(Device, avdc_train::device::DeviceInfo)> {
        let (device, info) = avdc_train::device::open(&self.device)?;
        eprintln!("device {info}");
        Ok((device, info))
    }

    /// [`Self::open`]'s device.
    pub fn device(&self) -> anyhow::Result<Device> {
        Ok(self.open()?.0)
    }
}

/// `--set`.
#[derive(Debug, Clone, clap::Args)]
pub struct SetFlags {
    /// Config override, repeatable (`--set train.steps=1000`). On a run that exists (a resume, an evaluation)
    /// only what a resume may change: how long and how often, where the data and the text encoder's files
    /// are, `sample.*`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<avdc_train::trainer::config::Override>,
}

/// How a trained model is sampled: the flags `avdc-eval` and `avdc-sample` share.
#[derive(Debug, Clone, clap::Args)]
pub struct SamplingFlags {
    /// Sampling steps: ddpm (all of the run's diffusion.timesteps) or a number of DDIM steps, 1 up to it.
    /// Default: the run's sample.steps.
    #[arg(long, alias = "sampling")]
    pub steps: Option<avdc_train::trainer::config::SamplingSteps>,
    /// Classifier-free guidance weight (a finite float). Default: the run's sample.guidance.
    #[arg(long, value_parser = guidance_arg)]
    pub guidance: Option<f64>,
    /// Which weights: the EMA ones (what the original samples with) or the online ones.
    #[arg(long, value_enum, default_value_t = avdc_train::checkpoint::WeightsChoice::Ema)]
    pub weights: avdc_train::checkpoint::WeightsChoice,
    /// Overrides of the run's saved config: where its data and text-encoder files are now (a run folder
    /// that moved), `sample.*`.
    #[command(flatten)]
    pub set: SetFlags,
    /// Device.
    #[command(flatten)]
    pub device: DeviceFlag,
}

impl SamplingFlags {
    /// The model at `checkpoint`, sampled as these flags say.
    pub fn model(
        &self,
        checkpoint: std::path::PathBuf,
    ) -> anyhow::Result<avdc_train::checkpoint::ModelSampling> {
        Ok(avdc_train::checkpoint::ModelSampling {
            checkpoint,
            weights: self.weights,
            sets: self.set.sets.clone(),
            steps: self.steps,
            guidance: self.guidance,
            device: self.device.device()?,
        })
    }
}

/// The flags of every tool that trains.
#[derive(Debug, Clone, clap::Args)]
pub struct RunFlags {
    /// Overrides.
    #[command(flatten)]
    pub set: SetFlags,
    /// Stop this invocation at step N (checkpointed); the run's own target stays train.steps.
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Checkpoint and exit 0 before this much wall time (e.g. 55m for an hourly cron job).
    #[arg(long, value_parser = parse_duration)]
    pub time_budget: Option<Duration>,
    /// Device.
    #[command(flatten)]
    pub device: DeviceFlag,
    /// Data parallel over these devices, e.g. cuda:0,cuda:1 or vulkan:0,vulkan:1 (cpu,cpu: two replicas on
    /// the CPU backend). train.batch_size is the global batch, split into equal slices, one per device; the
    /// gradients are summed on the first, which holds the optimizer. A run resumes on any device count.
    #[arg(long, value_delimiter = ',', value_parser = DeviceParser, conflicts_with = "device")]
    pub devices: Vec<String>,
}

impl RunFlags {
    /// [`avdc_train::trainer::TrainOptions`] for `run` with these flags; the signal handlers are installed.
    pub fn train_options(
        &self,
        run: std::path::PathBuf,
    ) -> anyhow::Result<avdc_train::trainer::TrainOptions> {
        let (device, devices) = self.devices()?;
        Ok(avdc_train::trainer::TrainOptions {
            resume_sets: self.set.sets.clone(),
            max_steps: self.max_steps,
            time_budget: self.time_budget,
            devices,
            command: command_line(),
            stop: avdc_train::trainer::StopFlag::install(),
            ..avdc_train::trainer::TrainOptions::new(run, device)
        })
    }

    /// The device of the model and optimizer (the first of `--devices`, else `--device`) and the `--devices`
    /// list (checked: no GPU twice; empty without one).
    pub fn devices(&self) -> anyhow::Result<(Device, Vec<Device>)> {
        let mut devices = Vec::with_capacity(self.devices.len());
        for (device, info) in avdc_train::device::open_list(&self.devices)? {
            eprintln!("device {info}");
            devices.push(device);
        }
        let main = match devices.first() {
            Some(d) => d.clone(),
            None => self.device.device()?,
        };
        Ok((main, devices))
    }
}

/// `--device` / `--devices` values: the device forms, listed in `--help`, checked against what this build can
/// run (the error names the feature to build with).
#[derive(Debug, Clone, Copy)]
struct DeviceParser;

impl clap::builder::TypedValueParser for DeviceParser {
    type Value = String;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<String, clap::Error> {
        let fail = |message: String| {
            let flag = arg.map_or("--device".to_string(), |a| format!("--{}", a.get_id()));
            clap::Error::raw(
                clap::error::ErrorKind::InvalidValue,
                format!("invalid value for {flag}: {message}\n"),
            )
            .with_cmd(cmd)
        };
        let s = value.to_string_lossy();
        if s.trim().is_empty() {
            return Err(fail("an empty device name".into()));
        }
        avdc_train::device::parse_device(&s)
            .map(|_| s.trim().to_string())
            .map_err(|e| fail(e.to_string()))
    }

    fn possible_values(
        &self,
    ) -> Option<Box<dyn Iterator<Item = clap::builder::PossibleValue> + '_>> {
        Some(Box::new(
            [
                "cpu", "flex", "vulkan", "vulkan:N", "wgpu", "wgpu:N", "cuda", "cuda:N",
            ]
            .into_iter()
            .map(clap::builder::PossibleValue::new),
        ))
    }
}

/// The command line, recorded in locks.
pub fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

/// Parses `55m`, `1h30m`, `90s`, `2h`, or plain seconds.
pub fn parse_duration(s: &str) -> Result<Duration, String> {
    let s = s.trim();
    let bad = || format!("bad duration {s:?} (examples: 55m, 1h30m, 90s)");
    if let Ok(secs) = s.parse::<f64>() {
        return Duration::try_from_secs_f64(secs).map_err(|_| bad());
    }
    let mut total = 0f64;
    let mut num = String::new();
    for c in s.chars() {
        if c.is_ascii_digit() || c == '.' {
            num.push(c);
            continue;
        }
        let v: f64 = num.parse().map_err(|_| bad())?;
        num.clear();
        total += v * match c {
            'h' => 3600.0,
            'm' => 60.0,
            's' => 1.0,
            _ => return Err(format!("bad duration unit {c:?} in {s:?} (use h, m, s)")),
        };
    }
    if !num.is_empty() {
        return Err(format!(
            "bad duration {s:?}: number without unit at the end"
        ));
    }
    Duration::try_from_secs_f64(total).map_err(|_| bad())
}

/// A guidance weight: any finite float (NaN and infinities would turn every sample into NaN).
pub fn guidance_arg(s: &str) -> Result<f64, String> {
    let valid = "valid: any finite number, e.g. 0, 1.5";
    let g: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number ({valid})"))?;
    if g.is_finite() {
        Ok(g)
    } else {
        Err(format!("{s} is not a valid guidance weight ({valid})"))
    }
}

/// A count of 1 or more.
pub fn positive_arg(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!(
            "{s:?} is out of range (valid: a whole number, 1 or more)"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations() {
        assert_eq!(parse_duration("55m").unwrap(), Duration::from_secs(3300));
        assert_eq!(parse_duration("1h30m").unwrap(), Duration::from_secs(5400));
        assert_eq!(parse_duration("90").unwrap(), Duration::from_secs(90));
        assert!(parse_duration("5x").is_err());
        assert!(parse_duration("5m3").is_err());
        assert!(parse_duration("inf").is_err());
        assert!(parse_duration("-3").is_err());
        assert!(parse_duration("99999999999999999999h").is_err());
    }
}
