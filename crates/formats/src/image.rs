//! PNG images: RGB frames and binary masks, encoded with a deliberate speed setting.
//!
//! `png`'s `Compression::Fast` encodes a noisy 640x480 RGB frame in about 3 ms against
//! 55 ms for the default `Balanced` (measured on the project's 2-core machine), for
//! files about 10 % larger; dataset writers use `Fast`.

use crate::FormatError;
use geom::Mask;
use std::path::Path;

/// Pixel layout of an 8-bit image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channels {
    /// One grey byte a pixel.
    Grey,
    /// Three bytes a pixel, R G B.
    Rgb,
}

impl Channels {
    fn count(self) -> usize {
        match self {
            Self::Grey => 1,
            Self::Rgb => 3,
        }
    }
}

/// An 8-bit image in memory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image8 {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Layout of `data`.
    pub channels: Channels,
    /// Row-major interleaved bytes.
    pub data: Vec<u8>,
}

impl Image8 {
    /// The pixels as interleaved RGB (a grey image's byte repeated three times).
    pub fn into_rgb(self) -> Vec<u8> {
        match self.channels {
            Channels::Rgb => self.data,
            Channels::Grey => self.data.iter().flat_map(|&g| [g, g, g]).collect(),
        }
    }
}

/// Encodes an 8-bit image as PNG bytes with `Compression::Fast`.
pub fn encode_png(width: u32, height: u32, channels: Channels, data: &[u8]) -> Vec<u8> {
    assert_eq!(data.len(), width as usize * height as usize * channels.count(), "buffer size");
    let mut out = Vec::with_capacity(data.len() / 2);
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(match channels {
            Channels::Grey => png::ColorType::Grayscale,
            Channels::Rgb => png::ColorType::Rgb,
        });
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        // Encoding into a Vec cannot fail for a correctly sized buffer.
        let mut w = enc.write_header().expect("PNG header into memory");
        w.write_image_data(data).expect("PNG data into memory");
        w.finish().expect("PNG end into memory");
    }
    out
}

/// Encodes a 16-bit grey image (BOP depth) as PNG bytes with `Compression::Fast`.
pub fn encode_png16(width: u32, height: u32, data: &[u16]) -> Vec<u8> {
    assert_eq!(data.len(), width as usize * height as usize, "buffer size");
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_be_bytes()).collect();
    let mut out = Vec::with_capacity(bytes.len() / 4);
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc.write_header().expect("PNG header into memory");
        w.write_image_data(&bytes).expect("PNG data into memory");
        w.finish().expect("PNG end into memory");
    }
    out
}

/// Reads a 16-bit grey PNG (BOP depth).
pub fn read_png16(path: &Path) -> Result<(u32, u32, Vec<u16>), FormatError> {
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    let err = |m: String| FormatError::Png { path: path.into(), msg: m };
    let dec = png::Decoder::new(std::io::Cursor::new(&bytes[..]));
    let mut reader = dec.read_info().map_err(|e| err(e.to_string()))?;
    let size = reader.output_buffer_size().ok_or_else(|| err("image too large".into()))?;
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(|e| err(e.to_string()))?;
    if info.color_type != png::ColorType::Grayscale || info.bit_depth != png::BitDepth::Sixteen {
        return Err(err(format!("expected 16-bit grey, got {:?} {:?}", info.color_type, info.bit_depth)));
    }
    let data = buf[..info.buffer_size()].chunks_exact(2).map(|b| u16::from_be_bytes([b[0], b[1]])).collect();
    Ok((info.width, info.height, data))
}

/// Writes an 8-bit image as PNG, atomically.
pub fn write_png(path: &Path, width: u32, height: u32, channels: Channels, data: &[u8]) -> Result<(), FormatError> {
    crate::io::write_atomic(path, &encode_png(width, height, channels, data))
}

/// Writes a mask as a grey PNG, foreground 255 on 0.
pub fn write_mask_png(path: &Path, mask: &Mask) -> Result<(), FormatError> {
    let bytes: Vec<u8> = mask.as_raw().iter().map(|&b| b * 255).collect();
    write_png(path, mask.width(), mask.height(), Channels::Grey, &bytes)
}

/// Decodes PNG bytes to 8-bit grey or RGB (alpha dropped, palettes and 16-bit reduced);
/// `path` only names the source in errors.
pub fn decode_png(path: &Path, bytes: &[u8]) -> Result<Image8, FormatError> {
    let err = |m: String| FormatError::Png { path: path.into(), msg: m };
    let mut dec = png::Decoder::new(std::io::Cursor::new(bytes));
    dec.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = dec.read_info().map_err(|e| err(e.to_string()))?;
    let size = reader.output_buffer_size().ok_or_else(|| err("image too large".into()))?;
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(|e| err(e.to_string()))?;
    buf.truncate(info.buffer_size());
    let (w, h) = (info.width, info.height);
    let (channels, data) = match info.color_type {
        png::ColorType::Grayscale => (Channels::Grey, buf),
        png::ColorType::GrayscaleAlpha => (Channels::Grey, buf.chunks_exact(2).map(|p| p[0]).collect()),
        png::ColorType::Rgb => (Channels::Rgb, buf),
        png::ColorType::Rgba => (Channels::Rgb, buf.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect()),
        other => return Err(err(format!("unsupported colour type {other:?}"))),
    };
    Ok(Image8 { width: w, height: h, channels, data })
}

/// Reads a PNG file (see [`decode_png`]).
pub fn read_png(path: &Path) -> Result<Image8, FormatError> {
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    decode_png(path, &bytes)
}

/// Reads a binary mask PNG (foreground 255 on 0; grey or RGB with equal channels).
/// A pixel that is neither 0 nor 255 makes it not binary: the error names the file.
pub fn read_mask_png(path: &Path) -> Result<Mask, FormatError> {
    let img = read_png(path)?;
    let grey: Vec<u8> = match img.channels {
        Channels::Grey => img.data,
        Channels::Rgb => {
            img.data.chunks_exact(3).map(|p| if p[0] == p[1] && p[1] == p[2] { p[0] } else { 1 }).collect()
        }
    };
    if let Some(i) = grey.iter().position(|&g| g != 0 && g != 255) {
        let (x, y) = (i % img.width as usize, i / img.width as usize);
        return Err(FormatError::invalid(
            path,
            format!("not a binary mask: pixel ({x}, {y}) is {}, not 0 or 255", grey[i]),
        ));
    }
    Mask::from_raw(img.width, img.height, grey).map_err(|e| FormatError::invalid(path, e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_png_round_trip_and_non_binary_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = Mask::new(7, 5);
        m.set(3, 2, true);
        let p = dir.path().join("m.png");
        write_mask_png(&p, &m).unwrap();
        assert_eq!(read_mask_png(&p).unwrap(), m);
        let q = dir.path().join("g.png");
        write_png(&q, 2, 1, Channels::Grey, &[0, 128]).unwrap();
        let e = read_mask_png(&q).unwrap_err().to_string();
        assert!(e.contains("g.png") && e.contains("(1, 0) is 128"), "{e}");
        std::fs::write(&q, b"not a png").unwrap();
        assert!(read_mask_png(&q).unwrap_err().to_string().contains("not a readable PNG"));
    }

    #[test]
    fn rgb_round_trip() {
        let data: Vec<u8> = (0..4 * 3 * 3).map(|i| (i * 7) as u8).collect();
        let bytes = encode_png(4, 3, Channels::Rgb, &data);
        let img = decode_png(Path::new("mem"), &bytes).unwrap();
        assert_eq!((img.width, img.height, img.channels), (4, 3, Channels::Rgb));
        assert_eq!(img.data, data);
    }
}
