//! The frame loop's state, the same with a window or without: each frame's work (extract,
//! match to the previous frame and to the keyframe) runs as one `Pending` task that the loop
//! polls once per frame, while the last finished frame is drawn.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use lightglue_wgpu::{
    ExtractOptions, Extractor, GpuContext, GpuFeatures, GpuMatchInfo, GpuMatches, Matcher, Pending,
};

use crate::draw::{key_style, trail_style, FrameImage, Link, Renderer, VERTICES_PER_MATCH};
use crate::frames::Source;

type Result<T> = std::result::Result<T, String>;

/// How the loop runs.
pub struct Settings {
    pub options: ExtractOptions,
    /// Frames of tracks drawn.
    pub trail: usize,
    /// Matches to a keyframe too, renewed every this many frames.
    pub keyframe: Option<usize>,
}

/// What one frame's work measured.
#[derive(Clone, Copy, Debug, Default)]
pub struct Times {
    pub extract: Duration,
    pub matching: Duration,
    pub draw: Duration,
}

/// A finished frame.
pub struct Tracked {
    pub t: usize,
    pub features: GpuFeatures,
    pub image: FrameImage,
    /// Matches from the previous frame, and what the matcher said.
    pub link: Option<(Link, GpuMatchInfo)>,
    /// Matches from the keyframe.
    pub key: Option<(Link, GpuMatchInfo)>,
    pub times: Times,
}

/// The output of a frame's task.
struct Done {
    features: GpuFeatures,
    previous: Option<(GpuMatches, GpuMatchInfo)>,
    key: Option<(GpuMatches, GpuMatchInfo)>,
    times: Times,
}

/// The loop's state.
pub struct Tracker {
    pub gpu: GpuContext,
    pub extractor: Arc<dyn Extractor>,
    pub matcher: Arc<Matcher>,
    pub renderer: Renderer,
    pub source: Source,
    settings: Settings,
    /// The last `trail + 1` finished frames, newest last.
    pub history: VecDeque<Tracked>,
    keyframe: Option<(usize, GpuFeatures)>,
    pending: Option<(
        usize,
        FrameImage,
        Pending<'static, lightglue_wgpu::Result<Done>>,
    )>,
    next: usize,
    /// Lists of frames that left the trail, for reuse.
    spare: Vec<GpuMatches>,
}

impl Tracker {
    pub fn new(
        gpu: GpuContext,
        (extractor, matcher): (Arc<dyn Extractor>, Arc<Matcher>),
        renderer: Renderer,
        source: Source,
        settings: Settings,
    ) -> Self {
        // The loop polls its tasks: no thread of the library waits for the GPU.
        gpu.set_caller_polls(true);
        Self {
            gpu,
            extractor,
            matcher,
            renderer,
            source,
            settings,
            history: VecDeque::new(),
            keyframe: None,
            pending: None,
            next: 0,
            spare: Vec::new(),
        }
    }

    /// Whether every frame of a finite source is done.
    pub fn finished(&self) -> bool {
        self.pending.is_none() && self.source.len().is_some_and(|n| self.next >= n)
    }

    /// Polls the frame in flight (never blocks); when it is done, it joins the history and
    /// the next frame's task starts. The newly finished frame, if any.
    pub fn step(&mut self) -> Result<Option<&Tracked>> {
        let mut finished = false;
        if let Some((t, _, task)) = &mut self.pending {
            if let Some(done) = task.poll() {
                let t = *t;
                let (_, image, _) = self.pending.take().expect("pending");
                let done = done.map_err(|e| format!("frame {t}: {e}"))?;
                self.finish(t, image, done);
                finished = true;
            }
        }
        if self.pending.is_none() && !self.finished() {
            self.start()?;
        }
        Ok(finished.then(|| self.history.back()).flatten())
    }

    /// Whether frame `t` becomes the keyframe.
    fn renews_keyframe(&self, t: usize) -> bool {
        self.settings
            .keyframe
            .is_some_and(|every| t.is_multiple_of(every))
    }

    fn list(&mut self) -> lightglue_wgpu::Result<GpuMatches> {
        match self.spare.pop() {
            Some(l) => Ok(l),
            None => {
                let cap = self.settings.options.max_keypoints.unwrap_or(4096);
                GpuMatches::new(&self.gpu, cap, VERTICES_PER_MATCH)
            }
        }
    }

    /// Makes frame `next` on the CPU, uploads it, and starts its task.
    fn start(&mut self) -> Result<()> {
        let t = self.next;
        self.next += 1;
        let frame = self.source.frame(t)?;
        let image = self
            .renderer
            .frame(self.gpu.device(), self.gpu.queue(), &frame);
        let previous = self.history.back().map(|f| f.features.clone());
        let renew = self.renews_keyframe(t);
        let key = self
            .keyframe
            .as_ref()
            .filter(|_| !renew)
            .map(|k| k.1.clone());
        let lists = (
            previous.is_some().then(|| self.list()).transpose(),
            key.is_some().then(|| self.list()).transpose(),
        );
        let (list_prev, list_key) = (
            lists.0.map_err(|e| e.to_string())?,
            lists.1.map_err(|e| e.to_string())?,
        );
        let (extractor, matcher) = (self.extractor.clone(), self.matcher.clone());
        let options = self.settings.options;
        let task = Pending::new(async move {
            let started = Instant::now();
            let features = extractor
                .extract_gpu_rgb8_async(&frame.rgb, frame.width, frame.height, &options)
                .await?;
            let extracted = Instant::now();
            let one = |other: Option<GpuFeatures>, list: Option<GpuMatches>| {
                let matcher = matcher.clone();
                let features = features.clone();
                async move {
                    match (other, list) {
                        (Some(o), Some(l)) => {
                            let info = matcher
                                .match_gpu_features_into_async(&o, &features, &l)
                                .await?;
                            Ok::<_, lightglue_wgpu::Error>(Some((l, info)))
                        }
                        _ => Ok(None),
                    }
                }
            };
            let previous = one(previous, list_prev).await?;
            let key = one(key, list_key).await?;
            let times = Times {
                extract: extracted - started,
                matching: extracted.elapsed(),
                draw: Duration::ZERO,
            };
            Ok(Done {
                features,
                previous,
                key,
                times,
            })
        });
        self.pending = Some((t, image, task));
        Ok(())
    }

    fn finish(&mut self, t: usize, image: FrameImage, done: Done) {
        let device = self.gpu.device();
        let link = |older: Option<&GpuFeatures>, m: Option<(GpuMatches, GpuMatchInfo)>| {
            let (list, info) = m?;
            Some((
                self.renderer.link(device, list, older?, &done.features),
                info,
            ))
        };
        let previous = self.history.back().map(|f| &f.features);
        let tracked = Tracked {
            t,
            link: link(previous, done.previous.clone()),
            key: link(self.keyframe.as_ref().map(|k| &k.1), done.key.clone()),
            features: done.features.clone(),
            image,
            times: done.times,
        };
        if self.renews_keyframe(t) {
            self.keyframe = Some((t, done.features.clone()));
        }
        self.history.push_back(tracked);
        while self.history.len() > self.settings.trail + 1 {
            let old = self.history.pop_front().expect("history");
            for (l, _) in [old.link, old.key].into_iter().flatten() {
                self.spare.push(l.list().clone());
            }
        }
    }

    /// Draws the newest finished frame with its trail into `target`; the time it took to
    /// record and submit.
    pub fn draw(&mut self, target: &wgpu::TextureView) -> Option<wgpu::SubmissionIndex> {
        let started = Instant::now();
        let newest = self.history.back()?;
        let size = newest.image.size;
        let trail = self.settings.trail;
        let mut links: Vec<_> = self
            .history
            .iter()
            .rev()
            .enumerate()
            .take(trail)
            .filter_map(|(age, f)| Some((&f.link.as_ref()?.0, trail_style(size, age, trail))))
            .collect();
        if let Some((k, _)) = &newest.key {
            links.push((k, key_style(size)));
        }
        // The keyframe's matches under the trail, oldest tracks first: the newest tracks and
        // their squares are on top.
        links.reverse();
        let mut enc = self
            .gpu
            .device()
            .create_command_encoder(&Default::default());
        self.renderer
            .draw(self.gpu.queue(), &mut enc, target, &newest.image, &links);
        let index = self.gpu.queue().submit([enc.finish()]);
        if let Some(f) = self.history.back_mut() {
            f.times.draw = started.elapsed();
        }
        Some(index)
    }
}

/// One line about a finished frame.
pub fn describe(f: &Tracked) -> String {
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let stop = |m: &Option<(Link, GpuMatchInfo)>| {
        m.as_ref()
            .map_or("-".to_string(), |(_, i)| i.stop_layer.to_string())
    };
    format!(
        "frame {}: {} keypoints, stop layer {} (keyframe {}), extract {:.0} ms, match {:.0} ms, draw {:.1} ms",
        f.t,
        f.features.count,
        stop(&f.link),
        stop(&f.key),
        ms(f.times.extract),
        ms(f.times.matching),
        ms(f.times.draw)
    )
}
