//! Panic payloads as text, for the worker threads (a job that panicked) and the panic catcher
//! around the handlers.

use std::any::Any;

/// The message of a panic payload (`&str` or `String`; else "panic").
pub fn panic_message(payload: &(dyn Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn str_and_string_payloads_give_their_text() {
        let (a, b, c): (Box<dyn Any + Send>, Box<dyn Any + Send>, Box<dyn Any + Send>) =
            (Box::new("boom"), Box::new(String::from("7")), Box::new(5u8));
        assert_eq!(panic_message(a.as_ref()), "boom");
        assert_eq!(panic_message(b.as_ref()), "7");
        assert_eq!(panic_message(c.as_ref()), "panic");
    }
}
