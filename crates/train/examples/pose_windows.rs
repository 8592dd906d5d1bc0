//! Draws the model's points, under the true pose, onto training windows of a BOP split:
//! a check that windows, their intrinsics and the 6D augmentation keep image and truth
//! together.
//!   cargo run --release -p train --example pose_windows -- BOP_DIR OUT_DIR

use formats::image::{Channels, write_png};
use models::pose::{Window, rotate_pose, warp_frame};
use std::path::Path;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = Path::new(&args[1]);
    let out = Path::new(&args[2]);
    std::fs::create_dir_all(out).expect("out");
    let mesh = formats::bop::read_ply(&dir.join("models/obj_000001.ply")).expect("ply");
    let items = formats::bop::read_split(dir, "train_pbr").expect("split");
    let size = 128;
    for (i, im) in items.iter().take(4).enumerate() {
        let img = formats::image::read_png(&im.rgb).expect("png");
        let (w0, h0) = (img.width as usize, img.height as usize);
        let g = &im.gt[0];
        let m = &g.cam_r_m2c;
        let r0 = [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]];
        for (j, angle) in [0.0f64, 0.7].into_iter().enumerate() {
            let (r, t) = rotate_pose(r0, g.cam_t_m2c, angle);
            let c: [f64; 3] =
                std::array::from_fn(|q| t[q] + (0..3).map(|p| r[q][p] * [0.0, 0.0, 75.0][p]).sum::<f64>());
            for (name, win) in [("full", Window::full((w0, h0))), ("centre", Window::on_centre(c, 150.0, im.k, 1.3))] {
                let x = warp_frame(&img.data, (w0, h0), win, size, (im.k[2], im.k[3]), angle);
                let k = win.intrinsics(im.k, size).map(f64::from);
                let plane = size * size;
                let mut rgb: Vec<u8> = (0..plane)
                    .flat_map(|p| (0..3).map(|ch| (x[ch * plane + p] * 255.0) as u8).collect::<Vec<_>>())
                    .collect();
                for v in mesh.vertices.iter().step_by(7) {
                    let p: [f64; 3] =
                        std::array::from_fn(|q| (0..3).map(|s| r[q][s] * f64::from(v[s])).sum::<f64>() + t[q]);
                    let (u, vv) = (k[0] * p[0] / p[2] + k[2], k[1] * p[1] / p[2] + k[3]);
                    let (u, vv) = (u.round() as i64, vv.round() as i64);
                    if u >= 0 && vv >= 0 && (u as usize) < size && (vv as usize) < size {
                        let o = (vv as usize * size + u as usize) * 3;
                        rgb[o..o + 3].copy_from_slice(&[255, 0, 255]);
                    }
                }
                write_png(&out.join(format!("{i}-{j}-{name}.png")), size as u32, size as u32, Channels::Rgb, &rgb)
                    .expect("png");
            }
        }
    }
}
