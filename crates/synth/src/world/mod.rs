//! Worlds: the appearance models `gen-soles` draws a scene's geometry with.
//!
//! A world recipe (`gen-soles --world FILE`, TOML) names one appearance model and, for
//! the randomised one, its ranges:
//! - `default`: today's look ([`crate::render`]); a dataset without `--world` is this.
//! - `random` ([`random`]): sole and plane colours over the whole range in every
//!   pairing, textures, sheen, one to three coloured area lights, and a camera model
//!   (white balance, vignetting, flare, defocus, motion blur, noise, JPEG).
//! - `heldout` ([`heldout`]): a separately written appearance model kept for
//!   evaluation only: no constant, threshold or training choice is made on it.
//!
//! Every world draws the same geometry and lighting tags from a seed (the appearance
//! has its own random stream), so one seed gives the same scenes, truth, masks and
//! COCO files in every world; only the photos differ.

pub mod heldout;
pub mod jpeg;
pub mod random;

use crate::SynthError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// An appearance model with its settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "appearance", rename_all = "lowercase", deny_unknown_fields)]
pub enum World {
    /// Today's look: a dark sole on a lighter plane under one point light.
    #[default]
    Default,
    /// The randomised world, its ranges.
    Random(Box<random::RandomWorld>),
    /// The held-out world (evaluation only).
    Heldout(heldout::HeldoutWorld),
}

impl World {
    /// Reads a world recipe; errors name the file and the problem.
    pub fn from_file(path: &Path) -> Result<Self, SynthError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            SynthError::InvalidArgument(format!("{}: cannot read the world recipe: {e}", path.display()))
        })?;
        Self::from_toml(&text).map_err(|e| SynthError::InvalidArgument(format!("{}: {e}", path.display())))
    }

    /// Parses and checks a world recipe.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let bad = |e: toml::de::Error| format!("not a world recipe: {}", e.message());
        let mut table: toml::Table = toml::from_str(text).map_err(bad)?;
        let appearance = match table.remove("appearance") {
            Some(toml::Value::String(a)) => a,
            Some(other) => return Err(format!("appearance = {other}: want \"default\", \"random\" or \"heldout\"")),
            None => return Err("no `appearance` key: want \"default\", \"random\" or \"heldout\"".into()),
        };
        // The rest of the table is the appearance model's settings, every key known.
        let rest = toml::to_string(&table).map_err(|e| e.to_string())?;
        let world = match appearance.as_str() {
            "default" => match table.keys().next() {
                Some(k) => return Err(format!("unknown key `{k}`: the default world has no settings")),
                None => World::Default,
            },
            "random" => World::Random(Box::new(toml::from_str(&rest).map_err(bad)?)),
            "heldout" => World::Heldout(toml::from_str(&rest).map_err(bad)?),
            other => return Err(format!("appearance = {other:?}: want \"default\", \"random\" or \"heldout\"")),
        };
        match &world {
            World::Default => {}
            World::Random(w) => w.check()?,
            World::Heldout(w) => w.check()?,
        }
        Ok(world)
    }

    /// The appearance model's name.
    pub fn name(&self) -> &'static str {
        match self {
            World::Default => "default",
            World::Random(_) => "random",
            World::Heldout(_) => "heldout",
        }
    }
}

/// A closed range `[lo, hi]` of a recipe, drawn uniformly.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Range(pub f32, pub f32);

impl Range {
    /// A draw from the range (`lo` when it is a point).
    pub fn draw(self, rng: &mut impl rand::Rng) -> f32 {
        use rand::RngExt;
        if self.1 > self.0 { rng.random_range(self.0..self.1) } else { self.0 }
    }

    /// Checks `lo <= hi`, both finite and within `[min, max]`.
    pub fn check(self, name: &str, min: f32, max: f32) -> Result<(), String> {
        let Range(lo, hi) = self;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi && lo >= min && hi <= max) {
            return Err(format!("{name} = [{lo}, {hi}]: want min <= max within [{min}, {max}]"));
        }
        Ok(())
    }
}

/// Checks a probability.
pub(crate) fn check_share(name: &str, p: f32) -> Result<(), String> {
    if (0.0..=1.0).contains(&p) { Ok(()) } else { Err(format!("{name} = {p}: want a share within [0, 1]")) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bundled_recipes_parse() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recipes");
        assert_eq!(World::from_file(&root.join("world-default.toml")).unwrap(), World::Default);
        assert_eq!(World::from_file(&root.join("world-random.toml")).unwrap().name(), "random");
        assert_eq!(World::from_file(&root.join("world-heldout.toml")).unwrap().name(), "heldout");
    }

    #[test]
    fn bad_recipes_say_why() {
        let e = World::from_toml("appearance = \"cartoon\"").unwrap_err();
        assert!(e.contains("cartoon"), "{e}");
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recipes/world-random.toml");
        let text = std::fs::read_to_string(root).unwrap();
        let e = World::from_toml(&text.replace("lightness = [0.04, 0.95]", "lightness = [0.9, 0.1]")).unwrap_err();
        assert!(e.contains("sole.lightness"), "{e}");
        let e = World::from_toml(&format!("{text}\nglitter = 3\n")).unwrap_err();
        assert!(e.contains("glitter"), "{e}");
        for world in ["default", "heldout"] {
            let e = World::from_toml(&format!("appearance = \"{world}\"\nglitter = 3\n")).unwrap_err();
            assert!(e.contains("glitter"), "{world}: {e}");
        }
    }
}
