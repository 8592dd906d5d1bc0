//! What `plan` carries inside: the templates of the gen-soles classes and the demo scene
//! (the files under `datasets/samples/sole/`, which a test keeps byte-identical to
//! gen-soles output).

/// `(class, PNG bytes)` of the bundled templates.
pub const TEMPLATES: [(&str, &[u8]); 3] = [
    ("child", include_bytes!("../../../datasets/samples/sole/templates/child.png")),
    ("sneaker", include_bytes!("../../../datasets/samples/sole/templates/sneaker.png")),
    ("women", include_bytes!("../../../datasets/samples/sole/templates/women.png")),
];

/// The demo scene: a left sneaker sole with three burrs and two clamps.
pub const DEMO_SCENE: &[u8] = include_bytes!("../../../datasets/samples/sole/scene.png");
