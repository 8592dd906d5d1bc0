//! What the planner carries inside: the templates of the gen-soles classes and the demo
//! scene (the files under `datasets/samples/sole/`, which a test keeps byte-identical to
//! gen-soles output).

use crate::PlanError;
use crate::template::{Template, grey_of};

/// `(class, PNG bytes)` of the bundled templates.
pub const TEMPLATES: [(&str, &[u8]); 3] = [
    ("child", include_bytes!("../../../datasets/samples/sole/templates/child.png")),
    ("sneaker", include_bytes!("../../../datasets/samples/sole/templates/sneaker.png")),
    ("women", include_bytes!("../../../datasets/samples/sole/templates/women.png")),
];

/// The bundled tool's `tool.json` (render-tool's output, kept in `datasets/tool/`).
pub const TOOL_JSON: &str = include_str!("../../../datasets/tool/tool.json");

/// The demo scene: a left sneaker sole with three burrs and two clamps.
pub const DEMO_SCENE: &[u8] = include_bytes!("../../../datasets/samples/sole/scene.png");

/// The bundled templates, decoded (one a core).
pub fn templates() -> Result<Vec<Template>, PlanError> {
    use rayon::prelude::*;
    TEMPLATES
        .par_iter()
        .map(|(class, bytes)| {
            let img = formats::image::decode_png(std::path::Path::new(class), bytes)
                .map_err(|e| PlanError::File(e.to_string()))?;
            Template::from_grey(class, &grey_of(&img), img.width, img.height)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_pose_models_tcp_is_the_bundled_tools() {
        let tool: serde_json::Value = serde_json::from_str(super::TOOL_JSON).unwrap();
        let tcp: Vec<f64> = tool["tcp_in_model_mm"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(tcp, models::pose::TOOL_TCP_MM);
    }
}
