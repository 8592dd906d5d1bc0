//! The loss-curve PNG drawn at the end of a run: every loss of the log against the step,
//! on a log scale, one colour each (in the order of the log's keys: black, red, blue,
//! green, orange, purple, ...), with grey lines at each power of ten and a tick every
//! tenth of the steps. The numbers themselves are in `log.jsonl`.

use crate::run::LogLine;
use formats::image::{Channels, encode_png};

const COLOURS: [[u8; 3]; 8] = [
    [0, 0, 0],
    [220, 40, 40],
    [40, 80, 220],
    [30, 150, 60],
    [240, 140, 0],
    [140, 60, 170],
    [0, 160, 170],
    [120, 120, 120],
];

/// The PNG bytes of the curve, `width` x `height`.
pub fn loss_curve(log: &[LogLine], width: u32, height: u32) -> Vec<u8> {
    let (w, h) = (width as usize, height as usize);
    let mut px = vec![255u8; w * h * 3];
    let (x0, y0, x1, y1) = (40usize, 10usize, w - 10, h - 30);
    let keys: Vec<String> = log.first().map(|l| l.losses.keys().cloned().collect()).unwrap_or_default();
    let series: Vec<Vec<(f64, f64)>> = keys
        .iter()
        .map(|k| {
            log.iter()
                .filter_map(|l| {
                    let v = l.losses.get(k)?.as_f64()?;
                    (v > 0.0 && v.is_finite()).then(|| (l.step as f64, v.log10()))
                })
                .collect()
        })
        .collect();
    let all = series.iter().flatten();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &(_, v) in all {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    let last = log.last().map_or(1.0, |l| l.step.max(1) as f64);
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    let (lo, hi) = (lo.floor(), hi.ceil().max(lo.floor() + 1.0));
    let mut set = |x: usize, y: usize, c: [u8; 3]| {
        if x < w && y < h {
            px[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&c);
        }
    };
    let sx = |s: f64| x0 as f64 + (s / last) * (x1 - x0) as f64;
    let sy = |v: f64| y1 as f64 - (v - lo) / (hi - lo) * (y1 - y0) as f64;
    // Decades and ticks.
    let mut d = lo;
    while d <= hi + 1e-9 {
        let y = sy(d).round() as usize;
        for x in x0..=x1 {
            set(x, y, [210, 210, 210]);
        }
        d += 1.0;
    }
    for i in 0..=10 {
        let x = (x0 as f64 + i as f64 / 10.0 * (x1 - x0) as f64).round() as usize;
        for y in y1..y1 + 6 {
            set(x, y, [0, 0, 0]);
        }
    }
    for x in x0..=x1 {
        set(x, y1, [0, 0, 0]);
    }
    for y in y0..=y1 {
        set(x0, y, [0, 0, 0]);
    }
    // Reverse order, so the total (first) is drawn on top.
    for (i, s) in series.iter().enumerate().rev() {
        let c = COLOURS[i % COLOURS.len()];
        for pair in s.windows(2) {
            let (ax, ay, bx, by) = (sx(pair[0].0), sy(pair[0].1), sx(pair[1].0), sy(pair[1].1));
            let n = ((bx - ax).abs().max((by - ay).abs()).ceil() as usize).max(1);
            for k in 0..=n {
                let t = k as f64 / n as f64;
                let (x, y) = (ax + t * (bx - ax), ay + t * (by - ay));
                set(x.round() as usize, y.round() as usize, c);
                set(x.round() as usize, y.round() as usize + 1, c);
            }
        }
    }
    encode_png(width, height, Channels::Rgb, &px)
}
