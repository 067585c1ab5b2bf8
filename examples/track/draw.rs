//! The render side: the frame as a dimmed grey background, then the tracks, each a
//! `GpuMatches` list drawn by `draw_indirect` with its endpoints pulled from the two frames'
//! keypoint buffers. Nothing here reads a match back.

use lightglue_wgpu::{GpuFeatures, GpuMatches};

/// Vertices per match: a segment quad and a square on its newer end (`tracks.wgsl`).
pub const VERTICES_PER_MATCH: u32 = 12;

/// What a track is drawn with (the uniform block of `tracks.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Style {
    pub size: [f32; 2],
    pub half_width: f32,
    pub head: f32,
    pub colour: [f32; 4],
    pub head_colour: [f32; 4],
}

/// The newest matches' squares: magenta, a colour the dimmed grey frame never has.
pub const HEAD: [f32; 4] = [1.0, 0.0, 1.0, 1.0];
/// The newest tracks, fading to [`OLD`] over the trail.
pub const NEW: [f32; 4] = [0.0, 1.0, 0.0, 1.0];
/// The oldest tracks of the trail.
pub const OLD: [f32; 4] = [0.0, 0.35, 1.0, 1.0];
/// Matches to the keyframe.
pub const KEY: [f32; 4] = [1.0, 0.8, 0.0, 1.0];

/// The two pipelines and the sampler.
pub struct Renderer {
    frame: wgpu::RenderPipeline,
    tracks: wgpu::RenderPipeline,
    sampler: wgpu::Sampler,
}

/// A frame uploaded for drawing.
pub struct FrameImage {
    pub size: [f32; 2],
    bind: wgpu::BindGroup,
}

/// Matches between two frames, ready to draw: the list, its style and bind group.
pub struct Link {
    list: GpuMatches,
    style: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

impl Link {
    /// The list it draws.
    pub fn list(&self) -> &GpuMatches {
        &self.list
    }
}

impl Renderer {
    /// Pipelines drawing into `format` targets.
    pub fn new(device: &wgpu::Device, format: wgpu::TextureFormat) -> Self {
        let module = |label, src: &str| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(src.into()),
            })
        };
        let frame = module("frame", include_str!("frame.wgsl"));
        let tracks = module("tracks", include_str!("tracks.wgsl"));
        let pipeline = |label, m: &wgpu::ShaderModule, vs, fs, topology| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: None,
                vertex: wgpu::VertexState {
                    module: m,
                    entry_point: Some(vs),
                    compilation_options: Default::default(),
                    buffers: &[],
                },
                primitive: wgpu::PrimitiveState {
                    topology,
                    ..Default::default()
                },
                depth_stencil: None,
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: m,
                    entry_point: Some(fs),
                    compilation_options: Default::default(),
                    targets: &[Some(format.into())],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let list = wgpu::PrimitiveTopology::TriangleList;
        Self {
            frame: pipeline("frame", &frame, "background", "grey", list),
            tracks: pipeline("tracks", &tracks, "track", "paint", list),
            sampler: device.create_sampler(&wgpu::SamplerDescriptor {
                label: Some("frame"),
                mag_filter: wgpu::FilterMode::Linear,
                min_filter: wgpu::FilterMode::Linear,
                ..Default::default()
            }),
        }
    }

    /// Uploads an RGB frame as a texture.
    pub fn frame(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        f: &crate::frames::Frame,
    ) -> FrameImage {
        let size = wgpu::Extent3d {
            width: f.width,
            height: f.height,
            depth_or_array_layers: 1,
        };
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("frame"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba8Unorm,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        let rgba: Vec<u8> = f
            .rgb
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect();
        queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            &rgba,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(4 * f.width),
                rows_per_image: None,
            },
            size,
        );
        let view = texture.create_view(&Default::default());
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("frame"),
            layout: &self.frame.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Sampler(&self.sampler),
                },
            ],
        });
        FrameImage {
            size: [f.width as f32, f.height as f32],
            bind,
        }
    }

    /// The matches `list` from `older`'s keypoints to `newer`'s, ready to draw.
    pub fn link(
        &self,
        device: &wgpu::Device,
        list: GpuMatches,
        older: &GpuFeatures,
        newer: &GpuFeatures,
    ) -> Link {
        let style = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("track style"),
            size: std::mem::size_of::<Style>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        fn entry(binding: u32, buffer: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
            wgpu::BindGroupEntry {
                binding,
                resource: buffer.as_entire_binding(),
            }
        }
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("track"),
            layout: &self.tracks.get_bind_group_layout(0),
            entries: &[
                entry(0, &style),
                entry(1, &list.pairs),
                entry(2, &older.keypoints),
                entry(3, &newer.keypoints),
            ],
        });
        Link { list, style, bind }
    }

    /// Draws `frame` and `links` (each with its style, drawn in order) into `target`.
    pub fn draw(
        &self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        target: &wgpu::TextureView,
        frame: &FrameImage,
        links: &[(&Link, Style)],
    ) {
        for (link, style) in links {
            queue.write_buffer(&link.style, 0, bytemuck::bytes_of(style));
        }
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("tracks"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: target,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: None,
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_pipeline(&self.frame);
        pass.set_bind_group(0, &frame.bind, &[]);
        pass.draw(0..3, 0..1);
        pass.set_pipeline(&self.tracks);
        for (link, _) in links {
            pass.set_bind_group(0, &link.bind, &[]);
            pass.draw_indirect(&link.list.draw, 0);
        }
    }
}

/// A render target of `size` that can be drawn into and copied out (headless output).
pub fn target(
    device: &wgpu::Device,
    (width, height): (u32, u32),
    format: wgpu::TextureFormat,
) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some("target"),
        size: wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        view_formats: &[],
    })
}

/// The style of a track `age` frames old in a trail of `trail` (the newest has squares).
pub fn trail_style(size: [f32; 2], age: usize, trail: usize) -> Style {
    let t = age as f32 / trail.max(1) as f32;
    let mut colour = [0.0; 4];
    for c in 0..4 {
        colour[c] = NEW[c] + (OLD[c] - NEW[c]) * t;
    }
    Style {
        size,
        half_width: 1.0,
        head: if age == 0 { 2.5 } else { 0.0 },
        colour,
        head_colour: HEAD,
    }
}

/// The style of the matches to the keyframe.
pub fn key_style(size: [f32; 2]) -> Style {
    Style {
        size,
        half_width: 0.5,
        head: 0.0,
        colour: KEY,
        head_colour: KEY,
    }
}
