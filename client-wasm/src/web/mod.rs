//! Browser bindings (wasm32 only): the `Client` class the page's shim drives.
//!
//! ```text
//!   client.js --(now_ms, bytes, joints, views, keys)--> Client --> App (pure) + Renderer (wgpu)
//!   client.js <--(frames to send, close requests, status JSON)-- Client
//! ```

mod render;

use farhand_protocol::message::Hand;
use glam::{Mat4, Vec2, Vec3, Vec4};
use wasm_bindgen::prelude::*;

use crate::app::{App, Mode};
use crate::hand::{self, JOINT_STRIDE, Replay};
use crate::link::LinkConfig;
use crate::scene::Instance;
use crate::transcript::Transcript;
use render::{MAX_VIEWS, Renderer, View};

fn us(now_ms: f64) -> u64 {
    if now_ms.is_finite() && now_ms > 0.0 {
        (now_ms * 1000.0) as u64
    } else {
        0
    }
}

/// Floats per XR view passed by the shim: viewport (4), projection (16), view (16).
const VIEW_STRIDE: usize = 36;

/// WebXR's projection maps depth to -1..1 (GL); wgpu wants 0..1.
fn gl_to_zero_one(p: Mat4) -> Mat4 {
    Mat4::from_cols(
        Vec4::X,
        Vec4::Y,
        Vec4::new(0.0, 0.0, 0.5, 0.0),
        Vec4::new(0.0, 0.0, 0.5, 1.0),
    ) * p
}

/// The operator client.
#[wasm_bindgen]
pub struct Client {
    app: App,
    renderer: Renderer,
    instances: Vec<Instance>,
    frames: u64,
}

#[wasm_bindgen]
impl Client {
    /// Creates the client on `canvas`. `options` is JSON: `{token, robot, name, mode}`.
    pub async fn create(
        canvas: web_sys::HtmlCanvasElement,
        options: String,
        now_ms: f64,
    ) -> Result<Client, JsValue> {
        console_error_panic_hook::set_once();
        #[derive(serde::Deserialize)]
        struct Opts {
            #[serde(default)]
            token: String,
            #[serde(default = "default_robot")]
            robot: String,
            #[serde(default = "default_name")]
            name: String,
            #[serde(default = "default_mode")]
            mode: String,
            #[serde(default)]
            both_hands: bool,
        }
        fn default_robot() -> String {
            "sim-1".into()
        }
        fn default_name() -> String {
            "operator".into()
        }
        fn default_mode() -> String {
            "desktop".into()
        }
        let o: Opts =
            serde_json::from_str(&options).map_err(|e| JsValue::from_str(&e.to_string()))?;
        let mode = Mode::parse(&o.mode).ok_or_else(|| JsValue::from_str("unknown mode"))?;
        let app = App::new(
            LinkConfig {
                token: o.token,
                name: o.name,
                robot_id: o.robot,
            },
            mode,
            us(now_ms),
        )
        .map_err(|e| JsValue::from_str(&e.to_string()))?;
        let mut app = app;
        app.stream_left = o.both_hands;
        let renderer = Renderer::new(canvas)
            .await
            .map_err(|e| JsValue::from_str(&e))?;
        Ok(Client {
            app,
            renderer,
            instances: Vec::new(),
            frames: 0,
        })
    }

    /// The adapter wgpu picked.
    pub fn adapter(&self) -> String {
        self.renderer.adapter_info.clone()
    }

    /// Frames drawn so far.
    pub fn frames(&self) -> f64 {
        self.frames as f64
    }

    /// Link timers and server messages.
    pub fn tick(&mut self, now_ms: f64) {
        self.app.tick(us(now_ms));
    }

    /// When the link's next timer is due (page clock, ms): the session's delayed ack or
    /// retransmission, the keepalive, a deadline. The shim calls `tick` then.
    pub fn next_timer(&mut self) -> Option<f64> {
        self.app.link().poll_timeout().map(|t| t as f64 / 1000.0)
    }

    /// Whether the shim should open a WebSocket now.
    pub fn wants_socket(&mut self, now_ms: f64) -> bool {
        self.app.link().wants_socket(us(now_ms))
    }

    /// The socket opened.
    pub fn on_open(&mut self, now_ms: f64) {
        self.app.link().on_open(us(now_ms));
    }

    /// The page is going away: queue a Bye (flush, then close the socket).
    pub fn goodbye(&mut self, now_ms: f64) {
        self.app.link().goodbye(us(now_ms));
    }

    /// The socket closed.
    pub fn on_close(&mut self, now_ms: f64) {
        self.app.link().on_close(us(now_ms));
    }

    /// One binary message from the server.
    pub fn on_bytes(&mut self, now_ms: f64, bytes: &[u8]) {
        self.app.link().on_bytes(us(now_ms), bytes);
    }

    /// Bytes the socket holds unsent of earlier sends (`WebSocket.bufferedAmount`, read
    /// before a flush): a backlog of more than [`crate::app::SEND_BACKLOG_NARROW`] means
    /// the uplink is narrower than what the page sends.
    pub fn set_send_backlog(&mut self, bytes: f64) {
        self.app.set_send_backlog(bytes.max(0.0) as u64);
    }

    /// How late the page's timers ran (ms past when they were due): its own lateness,
    /// which the link's RTT includes.
    pub fn set_page_lag(&mut self, now_ms: f64, lag_ms: f64) {
        self.app.set_page_lag(us(now_ms), us(lag_ms.max(0.0)));
    }

    /// The next frame to send, if any.
    pub fn poll_transmit(&mut self) -> Option<Vec<u8>> {
        self.app.link().poll_transmit()
    }

    /// A reason to close the socket, if the client wants it closed.
    pub fn take_close_request(&mut self) -> Option<String> {
        self.app.take_close_request()
    }

    /// A transcript as JSON `{text, final, source}`; returns an error text when refused.
    pub fn say(&mut self, now_ms: f64, transcript: String) -> Result<(), JsValue> {
        let t: Transcript =
            serde_json::from_str(&transcript).map_err(|e| JsValue::from_str(&e.to_string()))?;
        self.app
            .say(us(now_ms), t)
            .map_err(|e| JsValue::from_str(&e.to_string()))
    }

    /// `window.farhand.status()` as JSON.
    pub fn status(&self) -> String {
        serde_json::to_string(&self.app.status()).unwrap_or_else(|_| "{}".into())
    }

    /// Sets `desktop`, `immersive-vr` or `immersive-ar`.
    pub fn set_mode(&mut self, mode: &str) -> bool {
        match Mode::parse(mode) {
            Some(m) => {
                self.app.set_mode(m);
                true
            }
            None => false,
        }
    }

    /// Desktop key event (`KeyboardEvent.code`); true when used.
    pub fn key(&mut self, code: &str, down: bool) -> bool {
        self.app.key(code, down)
    }

    /// Desktop hand driving on/off.
    pub fn set_driving(&mut self, on: bool) {
        self.app.set_driving(on);
    }

    /// Orbit drag by pixels.
    pub fn drag(&mut self, dx: f32, dy: f32) {
        self.app.orbit.drag(Vec2::new(dx, dy));
    }

    /// Zoom by a wheel delta.
    pub fn wheel(&mut self, dy: f32) {
        self.app.orbit.zoom(dy);
    }

    /// Mouse over the canvas with the hand modifier: move the hand there.
    pub fn mouse_hand(&mut self, x: f32, y: f32, w: f32, h: f32) {
        self.app
            .mouse_hand(Vec2::new(x, y), Vec2::new(w.max(1.0), h.max(1.0)));
    }

    /// Desktop: puts the hand's index fingertip at a client-space point (metres).
    pub fn place_fingertip(&mut self, x: f32, y: f32, z: f32) {
        self.app.place_fingertip(Vec3::new(x, y, z));
    }

    /// The calibration targets where the scene draws them: JSON `[[x, y, z], ...]`, client
    /// space, in the order the flow asks for them.
    pub fn calibration_targets(&self) -> String {
        serde_json::to_string(&self.app.calibration_targets()).unwrap_or_else(|_| "[]".into())
    }

    /// Starts the calibration flow.
    pub fn calibrate(&mut self) {
        self.app.calibrate();
    }

    /// Records the current calibration point; false when there is no hand or no flow.
    pub fn calibrate_record(&mut self, now_ms: f64) -> bool {
        self.app.calibrate_record(us(now_ms))
    }

    /// Loads and starts a recorded hand trajectory (JSON lines or CSV).
    pub fn replay(&mut self, now_ms: f64, text: &str) -> Result<u32, JsValue> {
        let r = Replay::parse(text).map_err(|e| JsValue::from_str(&e.to_string()))?;
        let n = r.len() as u32;
        self.app.start_replay(us(now_ms), r);
        Ok(n)
    }

    /// Stops a replay.
    pub fn stop_replay(&mut self) {
        self.app.stop_replay();
    }

    /// Shows or hides the tracked hands.
    pub fn show_hands(&mut self, on: bool) {
        self.app.show_hands = on;
    }

    /// Draws the desktop view into a `w` x `h` canvas.
    pub fn render_desktop(&mut self, w: u32, h: u32) -> Result<(), JsValue> {
        let orbit = self.app.orbit;
        let view = View {
            viewport: [0.0, 0.0, w as f32, h as f32],
            view_proj: orbit.projection(w as f32 / h.max(1) as f32) * orbit.view(),
            eye: orbit.eye(),
        };
        self.app.scene(&mut self.instances);
        self.renderer
            .draw(w, h, &[view], &self.instances, [0.06, 0.07, 0.09, 1.0])
            .map_err(|e| JsValue::from_str(&e))?;
        self.frames += 1;
        Ok(())
    }

    /// One XR frame: `views` holds per view `[x, y, w, h]` (GL viewport, bottom-left
    /// origin), the 16-float projection and the 16-float view matrix; `left`/`right` hold
    /// 25 joints × 8 floats (empty when that hand is not tracked). Draws into a `w` x `h`
    /// canvas framebuffer.
    pub fn xr_frame(
        &mut self,
        now_ms: f64,
        w: u32,
        h: u32,
        views: &[f32],
        left: &[f32],
        right: &[f32],
    ) -> Result<(), JsValue> {
        let now = us(now_ms);
        self.app.tick(now);
        // The viewer: midway between the eyes, oriented as the first view.
        let eyes: Vec<Mat4> = views
            .chunks_exact(VIEW_STRIDE)
            .take(MAX_VIEWS)
            .map(|v| {
                let mut m = [0.0f32; 16];
                m.copy_from_slice(&v[20..36]);
                Mat4::from_cols_array(&m).inverse()
            })
            .collect();
        if let Some(first) = eyes.first() {
            let centre = eyes
                .iter()
                .map(|m| m.transform_point3(Vec3::ZERO))
                .sum::<Vec3>()
                / eyes.len() as f32;
            let (_, rot, _) = first.to_scale_rotation_translation();
            self.app.viewer(
                now,
                farhand_protocol::message::Pose {
                    position: centre.to_array(),
                    orientation: rot.to_array(),
                },
            );
        }
        for (hand, data) in [(Hand::Left, left), (Hand::Right, right)] {
            if data.len() == 25 * JOINT_STRIDE {
                match hand::from_xr_joints(hand, now, data) {
                    Ok(f) => self.app.hand_frame(now, f),
                    Err(_) => self.app.hand_lost(hand),
                }
            } else {
                self.app.hand_lost(hand);
            }
        }
        let mut vs = Vec::new();
        for v in views.chunks_exact(VIEW_STRIDE).take(MAX_VIEWS) {
            let mut p = [0.0f32; 16];
            p.copy_from_slice(&v[4..20]);
            let mut m = [0.0f32; 16];
            m.copy_from_slice(&v[20..36]);
            let proj = gl_to_zero_one(Mat4::from_cols_array(&p));
            let view = Mat4::from_cols_array(&m);
            let eye = view.inverse().transform_point3(Vec3::ZERO);
            // GL viewports count from the bottom; wgpu's from the top.
            let y = h as f32 - (v[1] + v[3]);
            vs.push(View {
                viewport: [v[0], y, v[2], v[3]],
                view_proj: proj * view,
                eye,
            });
        }
        if vs.is_empty() {
            return Err(JsValue::from_str("no XR views"));
        }
        let clear = if self.app.mode() == Mode::ImmersiveAr {
            [0.0, 0.0, 0.0, 0.0]
        } else {
            [0.06, 0.07, 0.09, 1.0]
        };
        self.app.scene(&mut self.instances);
        self.renderer
            .draw(w, h, &vs, &self.instances, clear)
            .map_err(|e| JsValue::from_str(&e))?;
        self.frames += 1;
        Ok(())
    }

    /// Size the renderer last drew at.
    pub fn size(&self) -> Vec<u32> {
        let (w, h) = self.renderer.size();
        vec![w, h]
    }
}
