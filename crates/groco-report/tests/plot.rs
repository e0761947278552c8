//! Raster plots: axis mapping of a line chart, log axis, nice ticks, bitmap text, image-grid
//! placement, and PNG round trip.

use groco_core::geometry::Rgb8;
use groco_report::plot::*;

const RED: [u8; 3] = [220, 20, 20];
const GREEN: [u8; 3] = [20, 160, 20];
const BLUE: [u8; 3] = [20, 20, 220];

fn px(img: &Rgb8, x: usize, y: usize) -> [u8; 3] {
    let i = 3 * (y * img.width + x);
    [img.data[i], img.data[i + 1], img.data[i + 2]]
}

fn rows_with(img: &Rgb8, x: usize, c: [u8; 3]) -> Vec<usize> {
    (0..img.height).filter(|&y| px(img, x, y) == c).collect()
}

fn series(name: &str, points: Vec<(f64, f64)>, color: [u8; 3]) -> Series {
    Series { name: name.into(), points, color }
}

#[test]
fn horizontal_series_lands_on_mapped_row() {
    let mut chart = LineChart::new("loss", 400, 300);
    chart.x_label = "step".into();
    chart.y_label = "value".into();
    chart.y_range = Some((0.0, 10.0));
    chart.series.push(series("", (0..=100).map(|i| (i as f64, 2.5)).collect(), RED));
    let ax = chart.axes();
    assert_eq!(ax.x_range, (0.0, 100.0));
    assert_eq!(ax.y_range, (0.0, 10.0));
    // Mapping written out independently of Axes::y_to_px: a quarter of the way up from the bottom.
    let row = (ax.bottom as f64 - 0.25 * (ax.bottom - ax.top) as f64).round() as usize;
    assert_eq!(ax.y_to_px(2.5).round() as usize, row);
    let img = chart.render();
    assert_eq!((img.width, img.height), (400, 300));
    for x in ax.left..=ax.right {
        assert_eq!(px(&img, x, row), RED, "column {x}");
    }
    // Exactly one red row, and no red outside the plot area's x extent.
    assert_eq!(rows_with(&img, (ax.left + ax.right) / 2, RED), vec![row]);
    assert_ne!(px(&img, ax.left - 2, row), RED);
    assert_ne!(px(&img, ax.right + 2, row), RED);
    // The y ticks of the fixed range are the nice 0, 2, 4, …, 10.
    assert_eq!(ax.y_ticks, vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
}

#[test]
fn sloped_series_follows_linear_x_mapping() {
    let mut chart = LineChart::new("", 300, 200);
    chart.y_range = Some((0.0, 100.0));
    chart.series.push(series("", vec![(0.0, 0.0), (100.0, 100.0)], BLUE));
    let ax = chart.axes();
    let img = chart.render();
    // At x = 30 the diagonal is at y = 30.
    let col = (ax.left as f64 + 0.3 * (ax.right - ax.left) as f64).round() as usize;
    let expect = ax.bottom as f64 - 0.3 * (ax.bottom - ax.top) as f64;
    let rows = rows_with(&img, col, BLUE);
    assert!(!rows.is_empty());
    assert!(rows.iter().all(|&r| (r as f64 - expect).abs() <= 1.5), "{rows:?} vs {expect}");
}

#[test]
fn log_y_maps_decades_evenly() {
    let mut chart = LineChart::new("log", 320, 240);
    chart.log_y = true;
    for (v, c) in [(1.0, RED), (10.0, GREEN), (100.0, BLUE)] {
        chart.series.push(series("", vec![(0.0, v), (50.0, v)], c));
    }
    chart.series.push(series("", vec![(0.0, -1.0), (10.0, 0.0)], [1, 2, 3])); // not drawable on log axis
    let ax = chart.axes();
    assert_eq!(ax.y_range, (1.0, 100.0));
    assert_eq!(ax.y_ticks, vec![1.0, 10.0, 100.0]);
    let img = chart.render();
    let col = (ax.left + ax.right) / 2;
    let r1 = rows_with(&img, col, RED);
    let r10 = rows_with(&img, col, GREEN);
    let r100 = rows_with(&img, col, BLUE);
    assert_eq!(r1, vec![ax.bottom]);
    assert_eq!(r100, vec![ax.top]);
    let mid = ((ax.top + ax.bottom) as f64 / 2.0).round() as usize;
    assert!(r10 == vec![mid] || r10 == vec![(ax.top + ax.bottom) / 2], "{r10:?} vs {mid}");
    // Mapping: equal pixel distance per decade, also beyond the drawn range.
    let d1 = ax.y_to_px(1.0) - ax.y_to_px(10.0);
    let d2 = ax.y_to_px(10.0) - ax.y_to_px(100.0);
    assert!((d1 - d2).abs() < 1e-9 && d1 > 0.0);
    assert!((ax.y_to_px(1000.0) - (ax.top as f64 - d1)).abs() < 1e-9);
    assert!(ax.y_to_px(0.0).is_nan());
    assert!(rows_with(&img, col, [1, 2, 3]).is_empty());
}

#[test]
fn log_y_ticks_over_many_decades_are_decades() {
    let mut chart = LineChart::new("", 320, 240);
    chart.log_y = true;
    chart.series.push(series("", vec![(0.0, 3e-4), (1.0, 0.7)], RED));
    let ax = chart.axes();
    assert_eq!(ax.y_range, (1e-4, 1.0));
    assert_eq!(ax.y_ticks, vec![1e-4, 1e-3, 1e-2, 1e-1, 1.0]);
    // A narrow log range gets 1-2-5 ticks.
    chart.y_range = Some((1.0, 10.0));
    assert_eq!(chart.axes().y_ticks, vec![1.0, 2.0, 5.0, 10.0]);
}

fn is_nice_step(step: f64) -> bool {
    let k = step.log10().floor();
    let m = step / 10f64.powf(k);
    [1.0, 2.0, 5.0, 10.0].iter().any(|&n| (m - n).abs() < 1e-6)
}

#[test]
fn ticks_are_nice_and_cover_the_range() {
    assert_eq!(nice_ticks(0.0, 1.0), vec![0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
    assert_eq!(nice_ticks(3.2, 97.0), vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]);
    assert_eq!(nice_ticks(0.013, 0.047), vec![0.01, 0.02, 0.03, 0.04, 0.05]);
    assert_eq!(nice_ticks(0.0, 30000.0), vec![0.0, 10000.0, 20000.0, 30000.0]);
    assert_eq!(nice_ticks_within(0.05, 1.17), vec![0.2, 0.4, 0.6, 0.8, 1.0]);
    let ranges = [
        (0.0, 1.0),
        (-3.7, 12.1),
        (0.9, 1.1),
        (1e-6, 9e-6),
        (123.0, 45678.0),
        (-1e9, -2e8),
        (0.0, 7.0),
        (0.0, 6.0),
        (0.0, 2.01),
        (99.0, 100.0),
        (0.5, 0.5000001),
    ];
    for (lo, hi) in ranges {
        let t = nice_ticks(lo, hi);
        assert!((4..=6).contains(&t.len()), "{lo}..{hi}: {t:?}");
        assert!(t[0] <= lo && *t.last().unwrap() >= hi, "{lo}..{hi} not covered by {t:?}");
        let step = t[1] - t[0];
        assert!(is_nice_step(step), "{lo}..{hi}: step {step}");
        // The nominal step m·10^k, m ∈ {1, 2, 5}; every tick is an integer multiple of it.
        let k = step.log10().floor();
        let nominal = (step / 10f64.powf(k)).round() * 10f64.powf(k);
        for w in t.windows(2) {
            assert!(((w[1] - w[0]) - nominal).abs() <= 1e-6 * nominal, "{t:?}");
        }
        for &v in &t {
            let q = v / nominal;
            assert!((q - q.round()).abs() < 1e-6 * q.abs().max(1.0), "{v} not a multiple of {nominal}");
        }
    }
    // Auto-ranged chart axes are widened to their covering ticks.
    let mut chart = LineChart::new("", 300, 200);
    chart.series.push(series("a", vec![(3.0, 0.31), (47.0, 0.87)], RED));
    let ax = chart.axes();
    assert_eq!(ax.x_ticks, vec![0.0, 10.0, 20.0, 30.0, 40.0, 50.0]);
    assert_eq!(ax.x_range, (0.0, 50.0));
    // Step 0.1 would need 7 ticks (0.3..0.9); 0.2 gives 5.
    assert_eq!(ax.y_ticks, vec![0.2, 0.4, 0.6, 0.8, 1.0]);
    assert_eq!(ax.y_range, (0.2, 1.0));
}

#[test]
fn text_pixels_appear_where_drawn_and_nowhere_else() {
    let mut img = Rgb8 { width: 60, height: 30, data: vec![255; 60 * 30 * 3] };
    draw_text(&mut img, 10, 5, "H-", BLUE, 2);
    assert_eq!(text_width("H-", 2), 22);
    // 'H' at scale 2: the classic 5x7 pattern, each dot a 2x2 block.
    let h = ["#...#", "#...#", "#...#", "#####", "#...#", "#...#", "#...#"];
    // '-': a bar on the middle row, all five columns.
    let dash = [".....", ".....", ".....", "#####", ".....", ".....", "....."];
    let mut ink = 0;
    for y in 0..30 {
        for x in 0..60 {
            let (gx, gy) = ((x as i64 - 10).div_euclid(2), (y as i64 - 5).div_euclid(2));
            let on = if (0..7).contains(&gy) && (0..5).contains(&gx) {
                h[gy as usize].as_bytes()[gx as usize] == b'#'
            } else if (0..7).contains(&gy) && (6..11).contains(&gx) {
                dash[gy as usize].as_bytes()[(gx - 6) as usize] == b'#'
            } else {
                false
            };
            let c = px(&img, x, y);
            assert_eq!(c, if on { BLUE } else { [255, 255, 255] }, "pixel ({x},{y})");
            ink += on as usize;
        }
    }
    assert_eq!(ink, 4 * (17 + 5));
    // Clipped text at the border neither panics nor wraps.
    let mut small = Rgb8 { width: 8, height: 8, data: vec![255; 8 * 8 * 3] };
    draw_text(&mut small, -3, -3, "W\u{e9}", BLUE, 1);
    draw_text(&mut small, 7, 7, "M", BLUE, 3);
    assert_eq!(px(&small, 7, 7), BLUE); // top-left dot of 'M'
                                        // Non-ASCII draws as '?'.
    assert_eq!(glyph('\u{e9}'), glyph('?'));
}

#[test]
fn vertical_text_is_rotated_counter_clockwise() {
    let mut img = Rgb8 { width: 10, height: 10, data: vec![255; 300] };
    draw_text_vertical(&mut img, 1, 8, "L", RED, 1);
    // 'L' = left column full + bottom row; rotated CCW its left column becomes the bottom row
    // (x = 1..=7, y = 8) and its bottom row becomes the right column (x = 7, y = 4..=8).
    let mut expected = vec![];
    for x in 1..=7 {
        expected.push((x, 8));
    }
    for y in 4..=7 {
        expected.push((7, y));
    }
    for y in 0..10 {
        for x in 0..10 {
            let on = expected.contains(&(x, y));
            assert_eq!(px(&img, x, y) == RED, on, "({x},{y})");
        }
    }
}

#[test]
fn nan_inf_and_empty_series_are_skipped() {
    let mut chart = LineChart::new("with gaps", 300, 200);
    chart.y_range = Some((0.0, 4.0));
    chart.series.push(series("gappy", vec![(0.0, 1.0), (1.0, f64::NAN), (2.0, f64::INFINITY), (4.0, 1.0)], GREEN));
    chart.series.push(series("empty", vec![], RED));
    chart.series.push(series("nan only", vec![(f64::NAN, 1.0)], BLUE));
    let ax = chart.axes();
    assert_eq!(ax.x_range, (0.0, 4.0));
    let img = chart.render();
    let row = ax.y_to_px(1.0).round() as usize;
    assert_eq!(px(&img, (ax.left + ax.right) / 2, row), GREEN, "finite neighbours are joined");
    // An entirely empty chart still draws its frame.
    let empty = LineChart::new("", 120, 90);
    let img = empty.render();
    let ax = empty.axes();
    assert_eq!(ax.x_range, (0.0, 1.0));
    assert_ne!(px(&img, ax.left - 1, (ax.top + ax.bottom) / 2), [255, 255, 255]);
    // Degenerate sizes do not panic.
    assert_eq!(LineChart::new("t", 0, 0).render().data.len(), 0);
    let tiny = LineChart::new("tiny title", 5, 4).render();
    assert_eq!(tiny.data.len(), 5 * 4 * 3);
}

#[test]
fn hline_is_dashed_at_its_row_and_in_legend() {
    let mut chart = LineChart::new("ratio", 300, 200);
    chart.y_range = Some((0.0, 2.0));
    chart.hlines.push((1.0, RED, "target 1.0".into()));
    chart.series.push(series("ratio", vec![(0.0, 0.2), (10.0, 0.4)], BLUE));
    let ax = chart.axes();
    let img = chart.render();
    let row = ax.y_to_px(1.0).round() as usize;
    let red: Vec<usize> = (ax.left..=ax.right).filter(|&x| px(&img, x, row) == RED).collect();
    // Dashes 5 on / 3 off from the left edge (left part of the row, away from the legend box).
    for x in ax.left..ax.left + 80 {
        assert_eq!(red.contains(&x), (x - ax.left) % 8 < 5, "x = {x}");
    }
    // The legend (top right) contains both colours.
    let legend_has = |c: [u8; 3]| {
        (ax.top..ax.top + 40).any(|y| ((ax.right - 120)..ax.right).any(|x| y != row && px(&img, x, y) == c))
    };
    assert!(legend_has(RED) && legend_has(BLUE));
}

fn solid(w: usize, h: usize, c: [u8; 3]) -> Rgb8 {
    Rgb8 { width: w, height: h, data: c.iter().copied().cycle().take(w * h * 3).collect() }
}

#[test]
fn grid_tile_placement_is_exact() {
    let (tw, th, lh) = (6usize, 3usize, 10usize);
    let mut grid = ImageGrid::new(2, tw, th, lh);
    // Tile 0: every pixel distinct, to check orientation.
    let t0 = Rgb8 { width: tw, height: th, data: (0..tw * th).flat_map(|i| [i as u8, 100, 200]).collect() };
    grid.add(&t0, "ab"); // only "a" fits a 6-px-wide strip
    grid.add(&solid(tw, th, GREEN), "");
    grid.add(&solid(2, 2, BLUE), "c"); // resized to 6x3
    assert_eq!(grid.len(), 3);
    assert_eq!(grid.size(), (2 + 2 * (6 + 2), 2 + 2 * (10 + 3 + 2)));
    assert_eq!(grid.tile_origin(0), (2, 12));
    assert_eq!(grid.tile_origin(1), (10, 12));
    assert_eq!(grid.tile_origin(2), (2, 27));
    let img = grid.render();
    assert_eq!((img.width, img.height), (18, 32));
    for y in 0..th {
        for x in 0..tw {
            assert_eq!(px(&img, 2 + x, 12 + y), [(y * tw + x) as u8, 100, 200]);
            assert_eq!(px(&img, 10 + x, 12 + y), GREEN);
            assert_eq!(px(&img, 2 + x, 27 + y), BLUE);
        }
    }
    // Everything outside tiles and label strips is white; label ink only inside the strips.
    let mut label_ink = [0usize; 3];
    for y in 0..img.height {
        for x in 0..img.width {
            let inside = |i: usize, below: bool| {
                let (ox, oy) = grid.tile_origin(i);
                (ox..ox + tw).contains(&x)
                    && if below { (oy..oy + th).contains(&y) } else { (oy - lh..oy).contains(&y) }
            };
            if (0..3).any(|i| inside(i, true)) {
                continue;
            }
            let c = px(&img, x, y);
            if c != [255, 255, 255] {
                let i = (0..3).find(|&i| inside(i, false)).unwrap_or_else(|| panic!("stray pixel at ({x},{y})"));
                assert_eq!(c, [0, 0, 0]);
                label_ink[i] += 1;
            }
        }
    }
    // 'a' (0x20,0x54,0x54,0x54,0x78) has 14 dots, 'c' (0x38,0x44,0x44,0x44,0x20) has 10.
    assert_eq!(label_ink, [14, 0, 10]);
    // Label 'a' is vertically centred in its strip (top at strip row (10 - 7) / 2 = 1): its last
    // column 0x78 has rows 3..=6 set, row 2 clear.
    let (ox, oy) = grid.tile_origin(0);
    let strip_top = oy - lh + 1;
    assert_eq!(px(&img, ox + 4, strip_top + 3), [0, 0, 0]);
    assert_eq!(px(&img, ox + 4, strip_top + 6), [0, 0, 0]);
    assert_eq!(px(&img, ox + 4, strip_top + 2), [255, 255, 255]);
}

#[test]
fn resize_nearest_replicates_pixels() {
    let src = Rgb8 { width: 2, height: 2, data: vec![1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4] };
    let big = resize_nearest(&src, 4, 4);
    let vals: Vec<u8> = big.data.chunks(3).map(|c| c[0]).collect();
    assert_eq!(vals, vec![1, 1, 2, 2, 1, 1, 2, 2, 3, 3, 4, 4, 3, 3, 4, 4]);
    let small = resize_nearest(&big, 2, 2);
    assert_eq!(small, src);
    // Malformed source: grey, no panic.
    let bad = Rgb8 { width: 3, height: 3, data: vec![0; 5] };
    assert_eq!(resize_nearest(&bad, 2, 1).data, vec![128; 6]);
}

#[test]
fn heatmap_endpoints_and_nan() {
    let m = heatmap_rgb8(&[0.0, 1.0, f32::NAN], 3, 1, None);
    // viridis(0) = #440154, viridis(1) = #fde725.
    assert_eq!(&m.data[0..3], &[0x44, 0x01, 0x54]);
    assert_eq!(&m.data[3..6], &[0xfd, 0xe7, 0x25]);
    assert_eq!(&m.data[6..9], &[0, 0, 0]);
}

#[test]
fn png_decodes_to_the_rendered_pixels() {
    let mut chart = LineChart::new("PNG check", 240, 160);
    chart.x_label = "epoch".into();
    chart.series.push(series("train", vec![(0.0, 3.0), (1.0, 2.0), (2.0, 1.5)], RED));
    chart.series.push(series("val", vec![(0.0, 3.2), (1.0, 2.4), (2.0, 2.1)], BLUE));
    let img = chart.render();
    let bytes = chart.to_png_bytes().unwrap();
    let dec = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height, info.color_type), (240, 160, png::ColorType::Rgb));
    assert_eq!(&buf[..240 * 160 * 3], &img.data[..]);
    // write_png writes the same image.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c.png");
    chart.write_png(&p).unwrap();
    assert_eq!(groco_core::io::image::read_image_rgb8(&p).unwrap(), img);
}

/// Writes sample charts and a grid for eyeballing: `GROCO_PLOT_PREVIEW=/tmp/p cargo test -p groco-report
/// --test plot -- --ignored preview`.
#[test]
#[ignore]
fn preview() {
    let dir = std::path::PathBuf::from(std::env::var("GROCO_PLOT_PREVIEW").expect("set GROCO_PLOT_PREVIEW"));
    std::fs::create_dir_all(&dir).unwrap();
    let mut chart = LineChart::new("Training loss", 640, 400);
    chart.x_label = "step".into();
    chart.y_label = "loss (log)".into();
    chart.log_y = true;
    chart.series.push(series("train", (1..400).map(|i| (i as f64 * 25.0, 2.0 / (i as f64).sqrt())).collect(), RED));
    chart.series.push(series(
        "val",
        (1..40).map(|i| (i as f64 * 250.0, 2.4 / (i as f64 * 10.0).sqrt())).collect(),
        BLUE,
    ));
    chart.write_png(&dir.join("loss.png")).unwrap();
    let mut ratio = LineChart::new("Ground ratio pred/gt", 640, 400);
    ratio.x_label = "epoch".into();
    ratio.y_label = "ratio".into();
    ratio.hlines.push((1.0, [0, 0, 0], "target 1.0".into()));
    ratio.series.push(series(
        "median ratio",
        (0..20).map(|i| (i as f64, 1.3 - 0.3 * (1.0 - (-(i as f64) / 4.0).exp()))).collect(),
        GREEN,
    ));
    ratio.write_png(&dir.join("ratio.png")).unwrap();
    let mut text = Rgb8 { width: 600, height: 60, data: vec![255; 600 * 60 * 3] };
    let ascii: String = (32u8..=126).map(|c| c as char).collect();
    draw_text(&mut text, 4, 4, &ascii[..48], [0, 0, 0], 2);
    draw_text(&mut text, 4, 30, &ascii[48..], [0, 0, 0], 2);
    groco_core::io::png::write_rgb8_png(&dir.join("font.png"), 600, 60, &text.data).unwrap();
    let mut grid = ImageGrid::new(3, 128, 40, 12);
    for i in 0..5 {
        let v: Vec<f32> = (0..64 * 20).map(|k| ((k % 64) as f32 * 0.1 + i as f32).sin()).collect();
        grid.add(&heatmap_rgb8(&v, 64, 20, None), &format!("tile {i} attention"));
    }
    let g = grid.render();
    groco_core::io::png::write_rgb8_png(&dir.join("grid.png"), g.width, g.height, &g.data).unwrap();
}

/// Whether colour `c` appears in the rectangle [x0, x1) × [y0, y1) of `img`.
fn has_colour(img: &Rgb8, (x0, x1): (usize, usize), (y0, y1): (usize, usize), c: [u8; 3]) -> bool {
    (y0..y1).any(|y| (x0..x1).any(|x| px(img, x, y) == c))
}

#[test]
fn legend_moves_to_the_corner_the_curves_leave_free() {
    // Rising from the bottom left to the top right: the top-left corner is free.
    let mut chart = LineChart::new("ratio", 300, 200);
    chart.y_range = Some((0.0, 1.0));
    chart.series.push(series("rising", (0..=100).map(|i| (i as f64, i as f64 / 100.0)).collect(), BLUE));
    let ax = chart.axes();
    let img = chart.render();
    let top = (ax.top, ax.top + 20);
    // Legend text (black) near the top-left corner, and none in the top-right corner, where the curve is.
    assert!(has_colour(&img, (ax.left, ax.left + 60), top, [0, 0, 0]), "no legend at the top left");
    assert!(!has_colour(&img, (ax.right - 60, ax.right), top, [0, 0, 0]), "legend over the curve");
    // The curve's end, at the top right, stays visible.
    assert!(has_colour(&img, (ax.right - 8, ax.right + 1), (ax.top, ax.top + 8), BLUE));

    // A flat low curve leaves the preferred top-right corner free: the legend stays there.
    let mut flat = LineChart::new("flat", 300, 200);
    flat.y_range = Some((0.0, 1.0));
    flat.series.push(series("flat", (0..=100).map(|i| (i as f64, 0.1)).collect(), BLUE));
    let ax = flat.axes();
    let img = flat.render();
    let top = (ax.top, ax.top + 20);
    assert!(has_colour(&img, (ax.right - 60, ax.right), top, [0, 0, 0]));
    assert!(!has_colour(&img, (ax.left, ax.left + 60), top, [0, 0, 0]));
}
