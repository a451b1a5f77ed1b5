//! A grid of animated faces drawn with gizmos: `cargo run --release --example grid --features example`
//! (from `crates/headmotion-bevy`). Each cell is one entity with a `HeadMotion`; the plugin steps them
//! as one batched crowd at 25 Hz and the drawing reads the interpolated `Landmarks` every frame.

use bevy::prelude::*;
use headmotion::{bundled, Face};
use headmotion_bevy::{HeadMotion, HeadMotionPlugin, Landmarks};

const COLS: usize = 6;
const ROWS: usize = 4;
const CELL: f32 = 200.0;

/// The cell an entity is drawn in.
#[derive(Component)]
struct Cell(Vec2);

fn main() {
    App::new()
        .add_plugins(DefaultPlugins.set(WindowPlugin {
            primary_window: Some(Window {
                title: "headmotion: a crowd of SUHMo-RNN heads".into(),
                resolution: ((COLS as f32 * CELL) as u32, (ROWS as f32 * CELL) as u32).into(),
                ..default()
            }),
            ..default()
        }))
        .add_plugins(HeadMotionPlugin {
            threads: 2,
            ..default()
        })
        .insert_resource(ClearColor(Color::srgb(0.97, 0.96, 0.94)))
        .add_systems(Startup, setup)
        .add_systems(Update, draw)
        .run();
}

fn setup(mut commands: Commands) {
    commands.spawn(Camera2d);
    let faces: Vec<Face> = bundled::face_names()
        .into_iter()
        .map(|n| Face::bundled(n).expect("bundled face"))
        .collect();
    for r in 0..ROWS {
        for c in 0..COLS {
            let i = r * COLS + c;
            let centre = Vec2::new(
                (c as f32 + 0.5 - COLS as f32 / 2.0) * CELL,
                (ROWS as f32 / 2.0 - r as f32 - 0.5) * CELL,
            );
            commands.spawn((
                HeadMotion::new(faces[i % faces.len()].clone(), 1000 + i as u64),
                Cell(centre),
            ));
        }
    }
}

/// The 68-point groups drawn as polylines (docs/SPEC.md section 1), closed ones repeat their start.
const GROUPS: [(std::ops::Range<usize>, bool); 9] = [
    (0..17, false),
    (17..22, false),
    (22..27, false),
    (27..31, false),
    (31..36, false),
    (36..42, true),
    (42..48, true),
    (48..60, true),
    (60..68, true),
];

fn draw(mut gizmos: Gizmos, q: Query<(&Landmarks, &Cell)>) {
    let ink = Color::srgb(0.15, 0.15, 0.2);
    let lips = Color::srgb(0.7, 0.25, 0.3);
    for (lm, cell) in &q {
        // model space [0, 1], y down -> the cell, y up
        let to_world = |p: Vec2| cell.0 + Vec2::new(p.x - 0.5, 0.5 - p.y) * CELL * 1.6;
        for (k, (range, closed)) in GROUPS.iter().enumerate() {
            let mut pts: Vec<Vec2> = range.clone().map(|i| to_world(lm.points[i])).collect();
            if *closed {
                pts.push(pts[0]);
            }
            gizmos.linestrip_2d(pts, if k >= 7 { lips } else { ink });
        }
    }
}
