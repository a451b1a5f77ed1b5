//! The plugin under `MinimalPlugins` (no window, no renderer): entities get landmarks that move, stay
//! finite, and are exactly the crate's own frames, interpolated to a 100 Hz render clock.

use std::time::Duration;

use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use headmotion::{CharacterSpec, Crowd, Face, Model, NoiseSettings};
use headmotion_bevy::{HeadMotion, HeadMotionCrowds, HeadMotionPlugin, Landmarks};

fn app(threads: usize) -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        HeadMotionPlugin {
            threads,
            ..Default::default()
        },
    ));
    // a 100 Hz game: every update advances the clocks by 10 ms, four renders per model frame
    app.insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_millis(10)));
    app
}

fn faces() -> Vec<Face> {
    ["face1", "face2", "face3", "mean"]
        .iter()
        .map(|n| Face::bundled(n).unwrap())
        .collect()
}

#[test]
fn landmarks_move_stay_finite_and_match_the_crate() {
    for threads in [1, 2] {
        let mut app = app(threads);
        let faces = faces();
        let ents: Vec<Entity> = (0..8u64)
            .map(|s| {
                let hm = HeadMotion::new(faces[s as usize % 4].clone(), 40 + s)
                    .with_noise(NoiseSettings::default());
                app.world_mut().spawn(hm).id()
            })
            .collect();
        app.update();
        let first: Vec<[Vec2; 68]> = ents
            .iter()
            .map(|e| app.world().get::<Landmarks>(*e).unwrap().points)
            .collect();
        for _ in 0..300 {
            app.update(); // 3 s of game time
        }
        let crowds = app.world().resource::<HeadMotionCrowds>();
        assert_eq!((crowds.batches(), crowds.characters()), (1, 8), "one batch of 8");
        assert!(crowds.last_error().is_none());
        // the crate's own crowd, same specs, stepped to the same frame
        let specs = (0..8u64)
            .map(|s| CharacterSpec::new(faces[s as usize % 4].clone(), 40 + s))
            .collect();
        let mut reference = Crowd::new(Model::bundled(), specs).unwrap();
        let lm0 = app.world().get::<Landmarks>(ents[0]).unwrap().clone();
        assert!((70..=80).contains(&lm0.frame), "3 s at 25 fps: {} frames", lm0.frame);
        for _ in 0..lm0.frame {
            reference.step();
        }
        for (i, e) in ents.iter().enumerate() {
            let lm = app.world().get::<Landmarks>(*e).unwrap();
            assert_eq!(lm.frame, lm0.frame);
            assert!(lm.points.iter().all(|p| p.x.is_finite() && p.y.is_finite()));
            assert_ne!(lm.points, first[i], "entity {i} moved");
            let want = reference.frame_at(i, lm.alpha);
            for k in 0..68 {
                assert_eq!([lm.points[k].x, lm.points[k].y], want[k], "entity {i} point {k}");
            }
        }
    }
}

#[test]
fn the_render_rate_sees_fractions_between_model_frames() {
    let mut app = app(1);
    let e = app
        .world_mut()
        .spawn(HeadMotion::new(Face::bundled("face1").unwrap(), 3))
        .id();
    let mut alphas = Vec::new();
    for _ in 0..40 {
        app.update();
        alphas.push(app.world().get::<Landmarks>(e).unwrap().alpha);
    }
    let distinct = {
        let mut a: Vec<i32> = alphas.iter().map(|a| (a * 100.0).round() as i32).collect();
        a.sort();
        a.dedup();
        a.len()
    };
    assert!(distinct >= 3, "a 100 Hz clock draws several fractions per 25 fps frame: {alphas:?}");
    assert!(alphas.iter().all(|a| (0.0..=1.0).contains(a)));
}

#[test]
fn despawn_change_and_late_arrivals() {
    let mut app = app(1);
    let f = Face::bundled("face2").unwrap();
    let a = app.world_mut().spawn(HeadMotion::new(f.clone(), 1)).id();
    let b = app.world_mut().spawn(HeadMotion::new(f.clone(), 2)).id();
    for _ in 0..50 {
        app.update();
    }
    let late = app.world_mut().spawn(HeadMotion::new(f.clone(), 3)).id();
    app.update();
    assert_eq!(app.world().resource::<HeadMotionCrowds>().batches(), 2, "late arrivals batch apart");
    assert_eq!(app.world().get::<Landmarks>(late).unwrap().frame, 0);
    // a new seed restarts that character only
    let before_b = app.world().get::<Landmarks>(b).unwrap().frame;
    app.world_mut().get_mut::<HeadMotion>(a).unwrap().seed = 99;
    app.update();
    app.update();
    assert!(app.world().get::<Landmarks>(a).unwrap().frame <= 1, "a restarted");
    assert!(app.world().get::<Landmarks>(b).unwrap().frame > before_b, "b kept going");
    // the late one leaves: its batch goes, the others stay
    app.world_mut().despawn(late);
    app.update();
    app.update();
    let crowds = app.world().resource::<HeadMotionCrowds>();
    assert_eq!((crowds.batches(), crowds.characters()), (1, 2));
    assert!(crowds.crowd_of(b).is_some() && crowds.crowd_of(late).is_none());
}

#[test]
fn a_batch_emptied_by_changes_or_despawns_is_dropped() {
    let mut app = app(1);
    let (f1, f2) = (Face::bundled("face1").unwrap(), Face::bundled("face2").unwrap());
    let ents: Vec<Entity> = (0..3)
        .map(|s| app.world_mut().spawn(HeadMotion::new(f1.clone(), s)).id())
        .collect();
    app.update();
    assert_eq!(app.world().resource::<HeadMotionCrowds>().batches(), 1);
    // every entity of the batch changes its face: they move to a new batch, the old one is dropped
    for &e in &ents {
        app.world_mut().get_mut::<HeadMotion>(e).unwrap().face = f2.clone();
    }
    for _ in 0..3 {
        app.update();
    }
    let crowds = app.world().resource::<HeadMotionCrowds>();
    assert_eq!((crowds.batches(), crowds.characters()), (1, 3), "the emptied batch is gone");
    let (crowd, _) = crowds.crowd_of(ents[0]).unwrap();
    assert_eq!(crowd.len(), 3);
    assert_eq!(crowd.face(0).points(), f2.points());
    for _ in 0..20 {
        app.update();
    }
    assert!(app.world().get::<Landmarks>(ents[2]).unwrap().frame > 0, "the new batch steps");
    // all despawned: nothing is left to step
    for e in ents {
        app.world_mut().despawn(e);
    }
    app.update();
    let crowds = app.world().resource::<HeadMotionCrowds>();
    assert_eq!((crowds.batches(), crowds.characters()), (0, 0));
}
