//! Per-pass errors of a pose network on validation frames: where the two passes of
//! `PoseNet::estimate` go wrong.
//!   cargo run --release -p train --example pose_passes -- RECIPE WEIGHTS.bpk BOP_DIR [N]

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use models::pose::{PoseNet, Window, warp_frame};
use std::path::Path;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let recipe: train::pose::PoseRecipe =
        toml::from_str(&std::fs::read_to_string(&args[1]).expect("recipe")).expect("parses");
    let dir = Path::new(&args[3]);
    let n: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(50);
    let obj = train::pose::Object::read(dir).expect("object");
    let cfg = train::pose::config_of(&recipe.model, &obj, 615.0, (640, 480));
    let device = Device::flex();
    let net: PoseNet = cfg.init(&device).try_load_file(&args[2]).expect("weights");
    let items = formats::bop::read_split(dir, "val").expect("split");
    let size = cfg.input[0];
    let mut sums = vec![[0f64; 3]; cfg.passes];
    for im in items.iter().take(n) {
        let img = formats::image::read_png(&im.rgb).expect("png");
        let (w0, h0) = (img.width as usize, img.height as usize);
        let rgb = img.into_rgb();
        let g = &im.gt[0];
        let m = &g.cam_r_m2c;
        let r = nalgebra::Matrix3::from_row_slice(m);
        let c_true = r * nalgebra::Vector3::new(0.0, 0.0, 76.25) + nalgebra::Vector3::from(g.cam_t_m2c);
        let mut win = Window::full((w0, h0));
        let mut line = String::new();
        for (p, sum) in sums.iter_mut().enumerate() {
            let x = warp_frame(&rgb, (w0, h0), win, size, (im.k[2], im.k[3]), 0.0);
            let out = net.forward(Tensor::<4>::from_data(TensorData::new(x, [1, 3, size, size]), &device));
            let pose = PoseNet::decode(&out, 0, win.intrinsics(im.k, size), size, &cfg.object);
            let c = nalgebra::Vector3::from(pose.centre(&cfg.object));
            let rp = nalgebra::Matrix3::from_fn(|i, j| pose.r[i][j]);
            let rot = geom::frames::angle_between_deg(&r, &rp);
            let (dxy, dz) = (((c - c_true).xy()).norm(), (c.z - c_true.z).abs());
            *sum = [sum[0] + dxy, sum[1] + dz, sum[2] + rot];
            line += &format!("  pass {p}: xy {dxy:6.1} z {dz:6.1} rot {rot:5.1} score {:.2}", pose.score);
            win = Window::on_centre(pose.centre(&cfg.object), cfg.object.extent(), im.k, models::pose::WINDOW_FACTOR);
        }
        println!("z {:5.0}{line}", c_true.z);
    }
    for (p, s) in sums.iter().enumerate() {
        let k = n.min(items.len()) as f64;
        println!("pass {p}: mean xy {:.1} mm, z {:.1} mm, rotation {:.1} deg", s[0] / k, s[1] / k, s[2] / k);
    }
}
