//! `aim serve`: a local web server where a person supervises a training run from a browser.
//!
//! - `GET /?token=T`: the page (`assets/serve.html`);
//! - `GET /ws?token=T`: the WebSocket of the page. The first page to connect controls; any
//!   other is read-only (its inputs are refused). Messages are JSON:
//!   - server to page: `hello` (role, env, method, action names, rate), `frame` (the picture as
//!     base64 PNG, a_r, whether the agent asks, Q^I and beta, the panels), `status`, `ack`
//!     (an input received), `error` (a refused message, with why);
//!   - page to server: `{"type": "action", "seq": n, "action": A, "t": ms}` (A: an action index
//!     on MiniGrid, `[steering, throttle]` in [-1, 1] on MetaDrive, null when released),
//!     `{"type": "pause"}`, `{"type": "resume"}`, `{"type": "drawn", "ms": [...]}` (latency
//!     samples of drawing frames).
//! - `GET /status?token=T`: the run's status as JSON (counters, the latest actions of B_h,
//!   latency percentiles, paused or waiting).
//!
//! Requests without the token are refused (403). The server binds to 127.0.0.1 unless told
//! otherwise. A malformed or out-of-range message is refused with an `error` reply and logged
//! to `serve.log` in the run directory.

pub mod trainer;

use std::collections::HashMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};

use trainer::{now_ms, Hub, Input};

/// The page, embedded in the binary.
pub const PAGE: &str = include_str!("../../assets/serve.html");

/// What a page needs to know of the run, sent on connecting.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Hello {
    pub env: String,
    pub method: String,
    /// MiniGrid: the names of the actions by index; MetaDrive: empty.
    pub action_names: Vec<String>,
    pub discrete: bool,
    pub act_dim: usize,
    /// Agent steps per second.
    pub rate_hz: f64,
    pub dir: PathBuf,
    /// Robot-gated methods ask for help; human-gated ones let the person take over.
    pub robot_gated: bool,
}

pub struct App {
    pub token: String,
    pub hub: Arc<Hub>,
    pub inputs: Mutex<Sender<Input>>,
    pub hello: Hello,
    /// The connection that controls, if any.
    controller: Mutex<Option<u64>>,
    next_conn: AtomicU64,
    log: Mutex<Option<std::fs::File>>,
}

impl App {
    pub fn new(token: String, hub: Arc<Hub>, inputs: Sender<Input>, hello: Hello) -> Self {
        let log = std::fs::OpenOptions::new().create(true).append(true).open(hello.dir.join("serve.log")).ok();
        Self { token, hub, inputs: Mutex::new(inputs), hello, controller: Mutex::new(None), next_conn: AtomicU64::new(1), log: Mutex::new(log) }
    }

    fn send(&self, i: Input) {
        let _ = self.inputs.lock().expect("not poisoned").send(i);
    }

    /// Records a refused message (and says so on stderr).
    fn refuse(&self, conn: u64, why: &str) {
        let line = format!("{:.0} connection {conn}: refused: {why}", now_ms());
        eprintln!("aim serve: {line}");
        if let Some(f) = self.log.lock().expect("not poisoned").as_mut() {
            let _ = writeln!(f, "{line}");
        }
    }

    fn authorised(&self, q: &HashMap<String, String>) -> bool {
        q.get("token").is_some_and(|t| t.len() == self.token.len() && t.bytes().zip(self.token.bytes()).fold(0u8, |acc, (a, b)| acc | (a ^ b)) == 0)
    }
}

pub fn router(app: Arc<App>) -> Router {
    Router::new().route("/", get(page)).route("/ws", get(ws)).route("/status", get(status)).with_state(app)
}

fn forbidden() -> Response {
    (StatusCode::FORBIDDEN, "missing or wrong token: open the URL `aim serve` printed\n").into_response()
}

async fn page(State(app): State<Arc<App>>, Query(q): Query<HashMap<String, String>>) -> Response {
    if !app.authorised(&q) {
        return forbidden();
    }
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8"), (header::CACHE_CONTROL, "no-store")], PAGE).into_response()
}

async fn status(State(app): State<Arc<App>>, Query(q): Query<HashMap<String, String>>) -> Response {
    if !app.authorised(&q) {
        return forbidden();
    }
    let st = app.hub.status.lock().expect("not poisoned").clone();
    ([(header::CONTENT_TYPE, "application/json")], st.to_string()).into_response()
}

async fn ws(State(app): State<Arc<App>>, Query(q): Query<HashMap<String, String>>, up: WebSocketUpgrade) -> Response {
    if !app.authorised(&q) {
        return forbidden();
    }
    up.on_upgrade(move |socket| connection(app, socket))
}

/// A page's message, checked: what the training thread gets, or why it is refused.
pub fn parse_message(text: &str, hello: &Hello) -> Result<Option<Input>, String> {
    let v: Value = serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
    let kind = v.get("type").and_then(Value::as_str).ok_or("no `type`")?;
    match kind {
        "pause" => Ok(Some(Input::Pause)),
        "resume" => Ok(Some(Input::Resume)),
        "drawn" => {
            let ms = v.get("ms").and_then(Value::as_array).ok_or("`drawn` needs `ms`: an array of numbers")?;
            if ms.len() > 10_000 {
                return Err("`drawn`: too many samples".into());
            }
            let samples = ms.iter().map(|x| x.as_f64().filter(|x| x.is_finite() && *x >= 0.0 && *x < 600_000.0).ok_or("`drawn`: samples must be numbers of ms")).collect::<Result<Vec<_>, _>>()?;
            Ok(Some(Input::Drawn(samples)))
        }
        "action" => {
            let seq = v.get("seq").and_then(Value::as_u64).ok_or("`action` needs `seq`: a non-negative integer")?;
            let t = v.get("t").and_then(Value::as_f64).filter(|t| t.is_finite()).unwrap_or(0.0);
            let a = v.get("action").ok_or("`action` needs `action`")?;
            let action = if a.is_null() {
                None
            } else if hello.discrete {
                let n = hello.action_names.len() as u64;
                // An integer (2, or 2.0 as a relayed float).
                let i = a.as_u64().or_else(|| a.as_f64().filter(|x| x.fract() == 0.0 && *x >= 0.0).map(|x| x as u64));
                let i = i.filter(|&i| i < n).ok_or_else(|| format!("`action` {a}: expected an action index in 0..{n}"))?;
                Some(vec![i as f32])
            } else {
                let arr = a.as_array().filter(|x| x.len() == hello.act_dim).ok_or_else(|| format!("`action` {a}: expected {} numbers in [-1, 1]", hello.act_dim))?;
                let v = arr.iter().map(|x| x.as_f64().filter(|x| x.is_finite() && (-1.0..=1.0).contains(x)).map(|x| x as f32)).collect::<Option<Vec<_>>>();
                Some(v.ok_or_else(|| format!("`action` {a}: expected {} numbers in [-1, 1]", hello.act_dim))?)
            };
            if action.is_none() && hello.discrete {
                return Ok(None);
            }
            Ok(Some(Input::Action { seq, action, t_key_ms: t, t_recv_ms: now_ms() }))
        }
        other => Err(format!("unknown message type `{other}` (expected action, pause, resume or drawn)")),
    }
}

async fn connection(app: Arc<App>, socket: WebSocket) {
    let conn = app.next_conn.fetch_add(1, Ordering::Relaxed);
    let controls = {
        let mut c = app.controller.lock().expect("not poisoned");
        if c.is_none() {
            *c = Some(conn);
            true
        } else {
            false
        }
    };
    let (mut tx, mut rx) = socket.split();
    let (direct_tx, mut direct_rx) = tokio::sync::mpsc::unbounded_channel::<String>();
    let mut frames = app.hub.frames.subscribe();
    // The hello first, then the latest frame, before anything the writer forwards.
    let hello = json!({ "type": "hello", "role": if controls { "control" } else { "viewer" }, "run": app.hello });
    let latest = app.hub.latest.lock().expect("not poisoned").clone();
    for text in std::iter::once(hello.to_string()).chain(latest.map(|l| l.to_string())) {
        if tx.send(Message::Text(text.into())).await.is_err() {
            if controls {
                *app.controller.lock().expect("not poisoned") = None;
            }
            return;
        }
    }
    if controls {
        app.send(Input::Connected);
    }
    // Writer: direct replies and every frame.
    let writer = tokio::spawn(async move {
        loop {
            let text = tokio::select! {
                m = direct_rx.recv() => match m { Some(m) => m, None => break },
                f = frames.recv() => match f {
                    Ok(f) => f.to_string(),
                    // A slow page skips frames rather than lagging behind.
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(_) => break,
                },
            };
            if tx.send(Message::Text(text.into())).await.is_err() {
                break;
            }
        }
    });
    while let Some(Ok(msg)) = rx.next().await {
        let text = match msg {
            Message::Text(t) => t.to_string(),
            Message::Close(_) => break,
            Message::Binary(_) => {
                app.refuse(conn, "a binary message (the page sends JSON text)");
                let _ = direct_tx.send(json!({"type": "error", "message": "binary messages are not accepted"}).to_string());
                continue;
            }
            _ => continue,
        };
        match parse_message(&text, &app.hello) {
            Ok(Some(input)) => {
                if !controls && !matches!(input, Input::Drawn(_)) {
                    app.refuse(conn, "an input from a read-only viewer");
                    let _ = direct_tx.send(json!({"type": "error", "message": "this page is read-only: another page controls the run"}).to_string());
                    continue;
                }
                if let Input::Action { seq, .. } = &input {
                    let _ = direct_tx.send(json!({"type": "ack", "seq": seq, "t": now_ms()}).to_string());
                }
                app.send(input);
            }
            Ok(None) => {}
            Err(why) => {
                let shown: String = text.chars().take(120).collect();
                app.refuse(conn, &format!("{why}: {shown}"));
                let _ = direct_tx.send(json!({"type": "error", "message": why}).to_string());
            }
        }
    }
    writer.abort();
    if controls {
        *app.controller.lock().expect("not poisoned") = None;
        app.send(Input::Disconnected);
    }
}

/// A random token of 128 bits, hex.
pub fn token() -> String {
    let mut bytes = [0u8; 16];
    let ok = std::fs::File::open("/dev/urandom").and_then(|mut f| std::io::Read::read_exact(&mut f, &mut bytes)).is_ok();
    if !ok {
        use std::hash::{BuildHasher, Hasher};
        for chunk in bytes.chunks_mut(8) {
            let mut h = std::collections::hash_map::RandomState::new().build_hasher();
            h.write_u128(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0));
            chunk.copy_from_slice(&h.finish().to_le_bytes());
        }
    }
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hello(discrete: bool) -> Hello {
        Hello { env: "e".into(), method: "aim".into(), action_names: if discrete { vec!["l".into(), "r".into(), "f".into(), "t".into()] } else { vec![] }, discrete, act_dim: if discrete { 1 } else { 2 }, rate_hz: 10.0, dir: PathBuf::new(), robot_gated: true }
    }

    #[test]
    fn messages_out_of_range_or_malformed_are_refused_with_why() {
        let d = hello(true);
        assert!(matches!(parse_message(r#"{"type":"action","seq":1,"action":2,"t":5}"#, &d), Ok(Some(Input::Action { seq: 1, .. }))));
        assert!(parse_message(r#"{"type":"action","seq":1,"action":4}"#, &d).unwrap_err().contains("0..4"));
        assert!(parse_message(r#"{"type":"action","seq":-1,"action":1}"#, &d).unwrap_err().contains("seq"));
        assert!(parse_message("{nope", &d).unwrap_err().contains("not JSON"));
        assert!(parse_message(r#"{"type":"fly"}"#, &d).unwrap_err().contains("unknown message type `fly`"));
        let c = hello(false);
        assert!(matches!(parse_message(r#"{"type":"action","seq":1,"action":[0.5,-1]}"#, &c), Ok(Some(Input::Action { action: Some(_), .. }))));
        assert!(matches!(parse_message(r#"{"type":"action","seq":1,"action":null}"#, &c), Ok(Some(Input::Action { action: None, .. }))));
        assert!(parse_message(r#"{"type":"action","seq":1,"action":[2,0]}"#, &c).unwrap_err().contains("[-1, 1]"));
        assert!(parse_message(r#"{"type":"action","seq":1,"action":[0]}"#, &c).unwrap_err().contains("2 numbers"));
        assert!(parse_message(r#"{"type":"drawn","ms":[1,"x"]}"#, &c).is_err());
    }

    #[test]
    fn tokens_are_long_and_differ() {
        let (a, b) = (token(), token());
        assert_eq!(a.len(), 32);
        assert_ne!(a, b);
    }
}
