//! The `[process.params]` of a world entry in a graph file, and the [`WorldConfig`] and object
//! sequence they give. The world process and the virtual-clock cell read the same table through
//! [`WorldParams`], so the cell the trials run is the cell `deftgrip run` runs.

use std::path::PathBuf;

use serde::Deserialize;

use crate::config::{
    ArmConfig, CameraConfig, DisturbanceConfig, GraspError, NoiseConfig, PullPulses,
};
use crate::{ObjectSpec, WorldConfig, objects};

/// `[process.params]` of a world process.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldParams {
    /// Object name in the library (one object for the whole run).
    #[serde(default)]
    pub object: Option<String>,
    /// Objects presented one after the other: when the grasp phase machine ends a pick
    /// (`grasp/phase` to Idle after Release or Failed), the cell is reset with the next one.
    /// Needs `grasp/phase` as an input.
    #[serde(default)]
    pub objects: Vec<String>,
    /// When the `objects` list runs out, present it again from the start (the benchmarks'
    /// endless picks); each presentation gets its own seed. Default false: the last object
    /// stays.
    #[serde(default)]
    pub repeat_objects: bool,
    /// A user object library instead of the built-in one.
    #[serde(default)]
    pub objects_file: Option<PathBuf>,
    /// Rate of truth, scene and tactile messages, hertz (≤ 1000).
    #[serde(default = "default_publish_hz")]
    pub publish_hz: f64,
    /// Seed of the first presentation; presentation k uses `seed + k`.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Tactels in total (half on each pad).
    #[serde(default)]
    pub tactels: Option<usize>,
    /// Wet pads.
    #[serde(default)]
    pub wet: Option<bool>,
    /// The camera the scene is projected for.
    #[serde(default)]
    pub camera: Option<CameraConfig>,
    /// The arm's approach and trajectory.
    #[serde(default)]
    pub arm: Option<ArmConfig>,
    /// Disturbances of the arm's motion.
    #[serde(default)]
    pub disturbance: Option<DisturbanceConfig>,
    /// A grasp pose error (paper 002).
    #[serde(default)]
    pub grasp_error: Option<GraspError>,
    /// Placement, friction and sensor noise.
    #[serde(default)]
    pub noise: Option<NoiseConfig>,
    /// Hold-and-disturb: pull the held object in periodic pulses (the slip-response benchmark,
    /// [`PullPulses`], [`crate::PullPulser`]).
    #[serde(default)]
    pub pull_pulses: Option<PullPulses>,
}

impl runtime::Validate for WorldParams {
    /// The cell at the rate of the entry's period, and the objects it presents.
    fn validate_params(&self, entry: &runtime::ProcessSpec) -> Result<(), runtime::Invalid> {
        let runtime::Release::Periodic(period) = entry.release else {
            return Err(runtime::Invalid::new(
                "",
                "a world process needs a period (its physics rate, e.g. \"1 ms\")",
            ));
        };
        let physics_hz = (1.0 / period.as_secs_f64()).round() as u32;
        self.config(physics_hz)
            .map_err(|e| runtime::Invalid::new(e.key, e.message))?;
        let library = self
            .library()
            .map_err(|e| runtime::Invalid::new("objects_file", e.to_string()))?;
        self.sequence(&library)
            .map_err(|e| runtime::Invalid::new(e.key, e.message))?;
        Ok(())
    }
}

fn default_publish_hz() -> f64 {
    1000.0
}

/// A world params table that cannot run, with the key it is about.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("params.{key}: {message}")]
pub struct WorldParamsError {
    /// The key, relative to `[process.params]`.
    pub key: String,
    /// What is wrong and what is accepted.
    pub message: String,
}

impl WorldParams {
    /// The simulated cell these params describe at `physics_hz` (the entry's period), every
    /// field not given taken from [`WorldConfig::default`], validated.
    pub fn config(&self, physics_hz: u32) -> Result<WorldConfig, WorldParamsError> {
        let d = WorldConfig::default();
        let cfg = WorldConfig {
            seed: self.seed.unwrap_or(d.seed),
            physics_hz,
            tactels: self.tactels.unwrap_or(d.tactels),
            wet: self.wet.unwrap_or(d.wet),
            camera: self.camera.clone().unwrap_or(d.camera),
            arm: self.arm.clone().unwrap_or(d.arm),
            disturbance: self.disturbance.clone().unwrap_or(d.disturbance),
            grasp_error: self.grasp_error.clone().unwrap_or(d.grasp_error),
            noise: self.noise.clone().unwrap_or(d.noise),
        };
        if let Some(pp) = &self.pull_pulses {
            pp.validate().map_err(|e| WorldParamsError {
                key: e.key.into(),
                message: e.message,
            })?;
        }
        if !(self.publish_hz.is_finite() && self.publish_hz > 0.0 && self.publish_hz <= 1000.0) {
            return Err(WorldParamsError {
                key: "publish_hz".into(),
                message: format!("{} is not a rate from above 0 to 1000 Hz", self.publish_hz),
            });
        }
        cfg.validate().map_err(|e| WorldParamsError {
            key: e.key.into(),
            message: if e.key == "physics_hz" {
                format!("{} (the entry's period sets it)", e.message)
            } else {
                e.message
            },
        })?;
        Ok(cfg)
    }

    /// The object library these params name: `objects_file`, or the built-in one.
    pub fn library(&self) -> Result<Vec<ObjectSpec>, runtime::ConfigError> {
        match &self.objects_file {
            Some(path) => objects::load(path),
            None => Ok(objects::builtin()),
        }
    }

    /// The objects presented, in order, each with its index in `library`.
    pub fn sequence(
        &self,
        library: &[ObjectSpec],
    ) -> Result<Vec<(u32, ObjectSpec)>, WorldParamsError> {
        let names: Vec<String> = match (&self.object, self.objects.is_empty()) {
            (Some(o), true) => vec![o.clone()],
            (None, false) => self.objects.clone(),
            _ => {
                return Err(WorldParamsError {
                    key: "objects".into(),
                    message: "give either `object` (one name) or `objects` (a list of names)"
                        .into(),
                });
            }
        };
        names
            .iter()
            .map(|name| {
                objects::find(library, name)
                    .map(|(id, spec)| (id as u32, spec.clone()))
                    .map_err(|message| WorldParamsError {
                        key: "objects".into(),
                        message,
                    })
            })
            .collect()
    }
}
