//! The one list of deftgrip's message types. Adding a message is its struct in `messages.rs`
//! and one line here: the line gives it its [`Message`](crate::Message) impl (type name, sealed
//! with a CRC or plain), puts it in [`TYPE_NAMES`], and teaches [`with_message_type!`] its name,
//! through which every reader that picks a type by name goes (the supervisor's watch, the
//! recorder, `deftgrip echo`, the stamp taps of `deftgrip run` and `top`).

macro_rules! registry {
    ($d:tt $( $kind:ident $t:ident = $name:literal; )+) => {
        $( registry!(@impl $kind $t $name); )+

        /// The iceoryx2 type name of every message type, in registry order.
        pub const TYPE_NAMES: &[&str] = &[$($name),+];

        /// One message of any registered type, by value: what an executor that is not iceoryx2
        /// (the virtual-clock cell) queues between processes. [`Message::wrap`] and
        /// [`Message::unwrap`] convert.
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub enum AnyMessage {
            $(
                #[doc = concat!("A `", $name, "`.")]
                $t($crate::$t),
            )+
        }

        impl AnyMessage {
            /// The iceoryx2 type name of the message held.
            pub fn type_name(&self) -> &'static str {
                match self {
                    $( AnyMessage::$t(_) => $name, )+
                }
            }
        }

        /// Runs `$body` with `$T` bound to the message type whose iceoryx2 type name is
        /// `$type_name`, or `$other` when no message type has that name:
        ///
        /// ```
        /// use shm_types::Message;
        /// let sealed = shm_types::with_message_type!("deftgrip.SlipState.v1", T => T::SEALED, else false);
        /// assert!(sealed);
        /// ```
        #[macro_export]
        macro_rules! with_message_type {
            ($d type_name:expr, $d T:ident => $d body:expr, else $d other:expr) => {{
                match $d type_name {
                    $( $name => {
                        #[allow(dead_code)]
                        type $d T = $d crate::$t;
                        $d body
                    } )+
                    _ => $d other,
                }
            }};
        }
    };
    (@impl sealed $t:ident $name:literal) => {
        impl $crate::Message for $crate::$t {
            const TYPE_NAME: &'static str = $name;
            const SEALED: bool = true;
            registry!(@any $t);
            fn seal_if_sealed(&mut self) {
                $crate::Sealed::seal(self)
            }
            fn crc_valid(&self) -> bool {
                $crate::Sealed::crc_ok(self)
            }
        }
    };
    (@any $t:ident) => {
        fn wrap(self) -> $crate::AnyMessage {
            $crate::AnyMessage::$t(self)
        }
        fn unwrap(m: &$crate::AnyMessage) -> Option<Self> {
            match m {
                $crate::AnyMessage::$t(v) => Some(*v),
                _ => None,
            }
        }
    };
    (@impl plain $t:ident $name:literal) => {
        impl $crate::Message for $crate::$t {
            const TYPE_NAME: &'static str = $name;
            const SEALED: bool = false;
            registry!(@any $t);
            fn seal_if_sealed(&mut self) {}
            fn crc_valid(&self) -> bool {
                true
            }
        }
    };
}

registry! {$
    sealed TactileSample = "deftgrip.TactileSample.v1";
    plain VisionIndexes = "deftgrip.VisionIndexes.v1";
    plain VisionEvent = "deftgrip.VisionEvent.v1";
    sealed SlipState = "deftgrip.SlipState.v1";
    sealed GripCommand = "deftgrip.GripCommand.v1";
    sealed ActuatorState = "deftgrip.ActuatorState.v1";
    sealed ArmCommand = "deftgrip.ArmCommand.v1";
    sealed ArmState = "deftgrip.ArmState.v1";
    plain PhaseEvent = "deftgrip.PhaseEvent.v1";
    plain GripDecision = "deftgrip.GripDecision.v1";
    plain Heartbeat = "deftgrip.Heartbeat.v1";
    plain Health = "deftgrip.Health.v2";
    plain BudgetViolation = "deftgrip.BudgetViolation.v1";
    sealed SafetyOrder = "deftgrip.SafetyOrder.v1";
    plain WorldTruth = "deftgrip.WorldTruth.v1";
    plain SceneState = "deftgrip.SceneState.v1";
}

#[cfg(test)]
mod tests {
    use crate::service::{ALL, Payload};
    use crate::{Message, TYPE_NAMES};

    #[test]
    fn every_topics_type_is_in_the_registry_under_its_own_name() {
        for t in ALL {
            if let Payload::Message(name) = t.payload {
                let found = with_message_type!(name, T => T::TYPE_NAME, else "");
                assert_eq!(found, name, "topic {}", t.name);
            }
        }
    }

    #[test]
    fn type_names_are_unique_and_versioned() {
        for (i, a) in TYPE_NAMES.iter().enumerate() {
            assert!(
                a.starts_with("deftgrip.") && a.contains(".v"),
                "{a} is not a versioned deftgrip type name"
            );
            assert!(!TYPE_NAMES[i + 1..].contains(a), "{a} twice");
            assert!(with_message_type!(*a, T => T::TYPE_NAME == *a, else false));
        }
        assert!(!with_message_type!("deftgrip.Nothing.v1", T => true, else false));
    }

    #[test]
    fn a_wrapped_message_unwraps_as_its_own_type_only() {
        use crate::{AnyMessage, SlipState, TactileSample};
        use bytemuck::Zeroable;
        let mut s = SlipState::zeroed();
        s.setpoint_n = 1.25;
        let any = s.wrap();
        assert_eq!(any.type_name(), SlipState::TYPE_NAME);
        assert_eq!(SlipState::unwrap(&any).map(|s| s.setpoint_n), Some(1.25));
        assert!(TactileSample::unwrap(&any).is_none());
        assert!(matches!(any, AnyMessage::SlipState(_)));
    }
}
