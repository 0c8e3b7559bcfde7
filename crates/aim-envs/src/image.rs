//! The RGB image both renderers draw into ([`crate::minigrid::render`] and
//! [`crate::metadrive::render`]); encoding it (PNG) is left to the caller.

/// An RGB image, row-major, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, data: vec![0; width * height * 3] }
    }

    /// Paints the pixels of columns `x0..x1` and rows `y0..y1` (clipped to the image) with `rgb`.
    pub fn fill(&mut self, x0: usize, y0: usize, x1: usize, y1: usize, rgb: [u8; 3]) {
        for y in y0..y1.min(self.height) {
            for x in x0..x1.min(self.width) {
                let o = (y * self.width + x) * 3;
                self.data[o..o + 3].copy_from_slice(&rgb);
            }
        }
    }
}
