//! `cart_pendulum -- inversion --animate`: the GIF it writes has one frame per 1/20 s of
//! the 10 s run, and shows each lane's pendulum where the run has it: hanging below the
//! rail in the first frame, upright above it in the last. Decoded with the `gif` crate.
//! Runs the `cart_pendulum` example binary that `cargo test` builds.

use super::shards::example;
use std::process::Command;

/// Frames of an animated GIF as RGBA images (plotters writes every frame full size).
fn frames(path: &std::path::Path) -> (u16, u16, Vec<Vec<u8>>) {
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options
        .read_info(std::fs::File::open(path).expect("the GIF exists"))
        .expect("a GIF");
    let (width, height) = (decoder.width(), decoder.height());
    let mut frames = Vec::new();
    while let Some(frame) = decoder.read_next_frame().expect("a frame") {
        assert_eq!((frame.width, frame.height), (width, height), "full frames");
        frames.push(frame.buffer.to_vec());
    }
    (width, height, frames)
}

/// How many pixels of rows `rows`, columns 120–360, are near `colour`.
fn count(frame: &[u8], width: u16, rows: std::ops::Range<usize>, colour: [u8; 3]) -> usize {
    let mut n = 0;
    for row in rows {
        for column in 120..360 {
            let i = 4 * (row * width as usize + column);
            let near = (0..3).all(|c| (frame[i + c] as i32 - colour[c] as i32).abs() < 40);
            n += near as usize;
        }
    }
    n
}

#[test]
fn the_cart_swing_up_animation_shows_both_lanes_hanging_then_upright() {
    let dir = std::env::temp_dir().join(format!("needle-animation-{}", std::process::id()));
    let status = Command::new(example("cart_pendulum"))
        .args(["inversion", "--lambdas", "1e-3", "--animate", "--out"])
        .arg(&dir)
        .output()
        .expect("the cart_pendulum example runs (cargo test builds it)");
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let (width, height, frames) = frames(&dir.join("animation.gif"));
    // Two lanes of 150 px, 1001 states shown every 5th: 201 frames.
    assert_eq!((width, height), (480, 300));
    assert_eq!(frames.len(), 201);
    // Lane l's rail is at row 75 + 150·l and the pole is 60 px long: the bob is within
    // rows 40–70 when upright and 80–110 when hanging (of the lane).
    let lanes = [(0, [31, 119, 180]), (150, [214, 39, 40])];
    for (top, colour) in lanes {
        let (above, below) = (top + 40..top + 70, top + 80..top + 110);
        let (first, last) = (&frames[0], frames.last().expect("frames"));
        assert!(
            count(first, width, below.clone(), colour) > 30,
            "lane at {top}: hanging"
        );
        assert_eq!(
            count(first, width, above.clone(), colour),
            0,
            "lane at {top}"
        );
        assert!(
            count(last, width, above, colour) > 30,
            "lane at {top}: upright"
        );
        assert_eq!(count(last, width, below, colour), 0, "lane at {top}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
