"""Messages that leave gearwatch: the outbox written with what it announces, its channels (webhook, e-mail, MQTT) and the subscriptions that route alarm events to them."""
