//! The wgpu renderer: three unit meshes drawn instanced with simple Lambert + rim shading,
//! one pass per frame with one viewport per view (one on the desktop, two in a headset).
//!
//! ```text
//!   scene::Instance list --sort by (blended, mesh)--> instance buffer
//!   views [viewport, view_proj, eye] --> uniform slots (dynamic offset)
//!   pass: clear colour+depth; for each view: set_viewport, draw each mesh range
//! ```

use glam::{Mat4, Vec3};
use wgpu::util::DeviceExt;

use crate::scene::{Instance, Mesh};

const SHADER: &str = r#"
struct View { view_proj: mat4x4<f32>, eye: vec4<f32>, light: vec4<f32> };
@group(0) @binding(0) var<uniform> u: View;

struct VIn {
  @location(0) pos: vec3<f32>, @location(1) normal: vec3<f32>,
  @location(2) m0: vec4<f32>, @location(3) m1: vec4<f32>, @location(4) m2: vec4<f32>,
  @location(5) m3: vec4<f32>, @location(6) color: vec4<f32>,
};
struct VOut {
  @builtin(position) clip: vec4<f32>, @location(0) world: vec3<f32>,
  @location(1) normal: vec3<f32>, @location(2) color: vec4<f32>,
};

@vertex fn vs(v: VIn) -> VOut {
  let m = mat4x4<f32>(v.m0, v.m1, v.m2, v.m3);
  let w = m * vec4<f32>(v.pos, 1.0);
  var o: VOut;
  o.clip = u.view_proj * w;
  o.world = w.xyz;
  o.normal = normalize((m * vec4<f32>(v.normal, 0.0)).xyz);
  o.color = v.color;
  return o;
}

@fragment fn fs(i: VOut) -> @location(0) vec4<f32> {
  let n = normalize(i.normal);
  let l = normalize(u.light.xyz);
  let vdir = normalize(u.eye.xyz - i.world);
  let diffuse = max(dot(n, l), 0.0);
  let fill = max(dot(n, -l), 0.0) * 0.25;
  let rim = pow(1.0 - max(dot(n, vdir), 0.0), 3.0) * 0.25;
  let c = i.color.rgb * (0.28 + 0.72 * diffuse + fill) + vec3<f32>(rim);
  return vec4<f32>(c * i.color.a, i.color.a);
}
"#;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Vertex {
    pos: [f32; 3],
    normal: [f32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct InstanceRaw {
    model: [[f32; 4]; 4],
    color: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ViewRaw {
    view_proj: [[f32; 4]; 4],
    eye: [f32; 4],
    light: [f32; 4],
}

/// Uniform slot stride (the minimum dynamic-offset alignment wgpu guarantees).
const SLOT: u64 = 256;
/// Most views per frame.
pub(crate) const MAX_VIEWS: usize = 2;
/// Most instances per frame.
const MAX_INSTANCES: usize = 4096;

/// One view to draw: a viewport in pixels (top-left origin), the view-projection matrix
/// (depth range 0..1) and the eye position for shading.
#[derive(Debug, Clone, Copy)]
pub(crate) struct View {
    pub(crate) viewport: [f32; 4],
    pub(crate) view_proj: Mat4,
    pub(crate) eye: Vec3,
}

struct MeshBuf {
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    count: u32,
}

pub(crate) struct Renderer {
    surface: wgpu::Surface<'static>,
    device: wgpu::Device,
    queue: wgpu::Queue,
    config: wgpu::SurfaceConfiguration,
    pipeline: wgpu::RenderPipeline,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    instances: wgpu::Buffer,
    meshes: [MeshBuf; 3],
    depth: wgpu::TextureView,
    pub(crate) adapter_info: String,
    sorted: Vec<Instance>,
}

fn cube() -> (Vec<Vertex>, Vec<u16>) {
    let mut v = Vec::new();
    let mut i = Vec::new();
    let faces: [([f32; 3], [f32; 3], [f32; 3]); 6] = [
        ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
        ([-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]),
        ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]),
        ([0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        ([0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]),
    ];
    for (n, a, b) in faces {
        let base = v.len() as u16;
        for (sa, sb) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let p = [0, 1, 2].map(|k| 0.5 * (n[k] + sa * a[k] + sb * b[k]));
            v.push(Vertex { pos: p, normal: n });
        }
        i.extend_from_slice(&[base, base + 1, base + 2, base, base + 2, base + 3]);
    }
    (v, i)
}

fn sphere(rings: u16, segs: u16) -> (Vec<Vertex>, Vec<u16>) {
    let mut v = Vec::new();
    let mut i = Vec::new();
    for r in 0..=rings {
        let th = std::f32::consts::PI * f32::from(r) / f32::from(rings);
        for s in 0..=segs {
            let ph = std::f32::consts::TAU * f32::from(s) / f32::from(segs);
            let n = [th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()];
            v.push(Vertex { pos: n, normal: n });
        }
    }
    let w = segs + 1;
    for r in 0..rings {
        for s in 0..segs {
            let a = r * w + s;
            let b = a + w;
            i.extend_from_slice(&[a, b, a + 1, a + 1, b, b + 1]);
        }
    }
    (v, i)
}

fn cylinder(segs: u16) -> (Vec<Vertex>, Vec<u16>) {
    let mut v = Vec::new();
    let mut i = Vec::new();
    for s in 0..=segs {
        let a = std::f32::consts::TAU * f32::from(s) / f32::from(segs);
        let (y, x) = a.sin_cos();
        v.push(Vertex {
            pos: [x, y, -0.5],
            normal: [x, y, 0.0],
        });
        v.push(Vertex {
            pos: [x, y, 0.5],
            normal: [x, y, 0.0],
        });
    }
    for s in 0..segs {
        let a = 2 * s;
        i.extend_from_slice(&[a, a + 2, a + 1, a + 1, a + 2, a + 3]);
    }
    for (z, nz) in [(0.5f32, 1.0f32), (-0.5, -1.0)] {
        let c = v.len() as u16;
        v.push(Vertex {
            pos: [0.0, 0.0, z],
            normal: [0.0, 0.0, nz],
        });
        for s in 0..=segs {
            let a = std::f32::consts::TAU * f32::from(s) / f32::from(segs);
            let (y, x) = a.sin_cos();
            v.push(Vertex {
                pos: [x, y, z],
                normal: [0.0, 0.0, nz],
            });
        }
        for s in 0..segs {
            let (p, q) = (c + 1 + s, c + 2 + s);
            if nz > 0.0 {
                i.extend_from_slice(&[c, p, q]);
            } else {
                i.extend_from_slice(&[c, q, p]);
            }
        }
    }
    (v, i)
}

fn mesh_buf(device: &wgpu::Device, (v, i): (Vec<Vertex>, Vec<u16>)) -> MeshBuf {
    MeshBuf {
        vertices: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("vertices"),
            contents: bytemuck::cast_slice(&v),
            usage: wgpu::BufferUsages::VERTEX,
        }),
        indices: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("indices"),
            contents: bytemuck::cast_slice(&i),
            usage: wgpu::BufferUsages::INDEX,
        }),
        count: i.len() as u32,
    }
}

fn depth_view(device: &wgpu::Device, w: u32, h: u32) -> wgpu::TextureView {
    device
        .create_texture(&wgpu::TextureDescriptor {
            label: Some("depth"),
            size: wgpu::Extent3d {
                width: w.max(1),
                height: h.max(1),
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth24Plus,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        })
        .create_view(&wgpu::TextureViewDescriptor::default())
}

fn mesh_index(m: Mesh) -> usize {
    match m {
        Mesh::Cube => 0,
        Mesh::Sphere => 1,
        Mesh::Cylinder => 2,
    }
}

impl Renderer {
    /// Creates the renderer on a canvas (WebGL2; the page may already have made the canvas's
    /// context `xrCompatible`, which wgpu then adopts).
    pub(crate) async fn new(canvas: web_sys::HtmlCanvasElement) -> Result<Self, String> {
        let (w, h) = (canvas.width().max(1), canvas.height().max(1));
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::GL;
        let instance = wgpu::Instance::new(desc);
        let surface = instance
            .create_surface(wgpu::SurfaceTarget::Canvas(canvas))
            .map_err(|e| format!("create surface: {e}"))?;
        let adapter = instance
            .request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: Some(&surface),
                apply_limit_buckets: false,
            })
            .await
            .map_err(|e| format!("no WebGL2 adapter: {e}"))?;
        let info = adapter.get_info();
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("farhand"),
                required_features: wgpu::Features::empty(),
                required_limits: wgpu::Limits::downlevel_webgl2_defaults()
                    .using_resolution(adapter.limits()),
                ..Default::default()
            })
            .await
            .map_err(|e| format!("request device: {e}"))?;
        let mut config = surface
            .get_default_config(&adapter, w, h)
            .ok_or("surface not supported by the adapter")?;
        let caps = surface.get_capabilities(&adapter);
        if let Some(f) = caps.formats.iter().find(|f| !f.is_srgb()) {
            config.format = *f;
        }
        if caps
            .alpha_modes
            .contains(&wgpu::CompositeAlphaMode::PreMultiplied)
        {
            config.alpha_mode = wgpu::CompositeAlphaMode::PreMultiplied;
        }
        surface.configure(&device, &config);

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("scene"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let bgl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("view"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: true,
                    min_binding_size: wgpu::BufferSize::new(std::mem::size_of::<ViewRaw>() as u64),
                },
                count: None,
            }],
        });
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("views"),
            size: SLOT * MAX_VIEWS as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("view"),
            layout: &bgl,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &uniforms,
                    offset: 0,
                    size: wgpu::BufferSize::new(std::mem::size_of::<ViewRaw>() as u64),
                }),
            }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("scene"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let vertex_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<Vertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3],
        };
        let instance_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<InstanceRaw>() as u64,
            step_mode: wgpu::VertexStepMode::Instance,
            attributes: &wgpu::vertex_attr_array![
                2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4, 6 => Float32x4
            ],
        };
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("scene"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs"),
                compilation_options: Default::default(),
                buffers: &[Some(vertex_layout), Some(instance_layout)],
            },
            primitive: wgpu::PrimitiveState {
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth24Plus,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: config.format,
                    blend: Some(wgpu::BlendState::PREMULTIPLIED_ALPHA_BLENDING),
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let instances = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("instances"),
            size: (MAX_INSTANCES * std::mem::size_of::<InstanceRaw>()) as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let meshes = [
            mesh_buf(&device, cube()),
            mesh_buf(&device, sphere(10, 16)),
            mesh_buf(&device, cylinder(20)),
        ];
        let depth = depth_view(&device, w, h);
        Ok(Renderer {
            surface,
            device,
            queue,
            config,
            pipeline,
            uniforms,
            bind_group,
            instances,
            meshes,
            depth,
            adapter_info: format!("{} ({:?})", info.name, info.backend),
            sorted: Vec::new(),
        })
    }

    /// Size of the drawing surface.
    pub(crate) fn size(&self) -> (u32, u32) {
        (self.config.width, self.config.height)
    }

    fn resize(&mut self, w: u32, h: u32) {
        let (w, h) = (w.max(1), h.max(1));
        if (w, h) != (self.config.width, self.config.height) {
            self.config.width = w;
            self.config.height = h;
            self.surface.configure(&self.device, &self.config);
            self.depth = depth_view(&self.device, w, h);
        }
    }

    /// Draws `instances` into every view of a `w` x `h` surface.
    pub(crate) fn draw(
        &mut self,
        w: u32,
        h: u32,
        views: &[View],
        instances: &[Instance],
        clear: [f64; 4],
    ) -> Result<(), String> {
        self.resize(w, h);
        let frame = match self.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(f)
            | wgpu::CurrentSurfaceTexture::Suboptimal(f) => f,
            other => {
                self.surface.configure(&self.device, &self.config);
                return Err(format!(
                    "no surface texture: {:?}",
                    std::mem::discriminant(&other)
                ));
            }
        };
        let target = frame
            .texture
            .create_view(&wgpu::TextureViewDescriptor::default());
        // Opaque first, blended last; grouped by mesh inside each.
        self.sorted.clear();
        self.sorted
            .extend(instances.iter().take(MAX_INSTANCES).copied());
        self.sorted
            .sort_by_key(|i| (i.color[3] < 1.0, mesh_index(i.mesh)));
        let raw: Vec<InstanceRaw> = self
            .sorted
            .iter()
            .map(|i| InstanceRaw {
                model: i.model.to_cols_array_2d(),
                color: i.color,
            })
            .collect();
        if !raw.is_empty() {
            self.queue
                .write_buffer(&self.instances, 0, bytemuck::cast_slice(&raw));
        }
        for (k, v) in views.iter().take(MAX_VIEWS).enumerate() {
            let u = ViewRaw {
                view_proj: v.view_proj.to_cols_array_2d(),
                eye: v.eye.extend(1.0).to_array(),
                light: [0.4, 0.9, 0.5, 0.0],
            };
            self.queue
                .write_buffer(&self.uniforms, SLOT * k as u64, bytemuck::bytes_of(&u));
        }
        // Contiguous ranges of one mesh.
        let mut ranges: Vec<(usize, u32, u32)> = Vec::new();
        for (n, i) in self.sorted.iter().enumerate() {
            let m = mesh_index(i.mesh);
            match ranges.last_mut() {
                Some((lm, _, end)) if *lm == m && *end == n as u32 => *end += 1,
                _ => ranges.push((m, n as u32, n as u32 + 1)),
            }
        }
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("scene"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &target,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: clear[0],
                            g: clear[1],
                            b: clear[2],
                            a: clear[3],
                        }),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.depth,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_vertex_buffer(1, self.instances.slice(..));
            for (k, v) in views.iter().take(MAX_VIEWS).enumerate() {
                let [x, y, vw, vh] = v.viewport;
                let x0 = x.clamp(0.0, w as f32);
                let y0 = y.clamp(0.0, h as f32);
                let vw = vw.min(w as f32 - x0).max(1.0);
                let vh = vh.min(h as f32 - y0).max(1.0);
                pass.set_viewport(x0, y0, vw, vh, 0.0, 1.0);
                pass.set_bind_group(0, &self.bind_group, &[(SLOT * k as u64) as u32]);
                for (m, start, end) in &ranges {
                    let mesh = &self.meshes[*m];
                    pass.set_vertex_buffer(0, mesh.vertices.slice(..));
                    pass.set_index_buffer(mesh.indices.slice(..), wgpu::IndexFormat::Uint16);
                    pass.draw_indexed(0..mesh.count, 0, *start..*end);
                }
            }
        }
        self.queue.submit([enc.finish()]);
        self.queue.present(frame);
        Ok(())
    }
}
