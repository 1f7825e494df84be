package mpcclient

import (
	"bytes"
	"os"
	"regexp"
	"testing"
)

// The authentication vectors of docs/PROTOCOL.md section 6 (key 00 01 .. 1f, client id
// 0x0102030405060708, epoch 0x1122334455667788, counter 1).
func TestAuthVectors(t *testing.T) {
	v := loadVectors(t)
	key := make([]byte, KeyBytes)
	for i := range key {
		key[i] = byte(i)
	}
	tr := Trailer{0x0102030405060708, 0x1122334455667788, 1}
	if got := SignDatagram(key, EncodePing(42), tr); !bytes.Equal(got, v["auth-ping"]) {
		t.Fatalf("signed ping\n got % x\nwant % x", got, v["auth-ping"])
	}
	c, plain, ok := VerifyDatagram(key, v["auth-pong"])
	if !ok || c != tr || !bytes.Equal(plain, v["pong"]) {
		t.Fatalf("auth-pong: ok %v trailer %+v plain % x", ok, c, plain)
	}
	bad := append([]byte(nil), v["auth-pong"]...)
	bad[20] ^= 1
	if _, _, ok := VerifyDatagram(key, bad); ok {
		t.Fatal("a changed byte still verifies")
	}
	doc, err := os.ReadFile(protocolDoc)
	if err != nil {
		t.Fatal(err)
	}
	js := func(name string) []byte {
		m := regexp.MustCompile("<!-- json-vector: " + name + " -->\\s*```text\\n(.*)\\n```").FindSubmatch(doc)
		if m == nil {
			t.Fatalf("no json-vector %s", name)
		}
		return m[1]
	}
	got, err := SignJSON(key, []byte(`{"Ping":1}`), tr)
	if err != nil || !bytes.Equal(got, js("auth-json-ping")) {
		t.Fatalf("signed JSON ping %s (%v)", got, err)
	}
	if c, ok := VerifyJSON(key, js("auth-json-pong")); !ok || c != tr {
		t.Fatalf("auth-json-pong: ok %v trailer %+v", ok, c)
	}
	if _, ok := VerifyJSON(key, bytes.Replace(js("auth-json-pong"), []byte(`"Pong":1`), []byte(`"Pong":2`), 1)); ok {
		t.Fatal("a changed reply still verifies")
	}
}
