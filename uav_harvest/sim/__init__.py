"""The world model (paper §II–III): grid maps, LoS shadowing, the channel, safety rules, rewards, scenarios and
the batched simulator. numpy only; the lowest layer above errors/resources."""
